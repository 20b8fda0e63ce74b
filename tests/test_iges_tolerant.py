"""Tolerant IGES reading (cadadapt.cad.iges, cadadapt.cad.iges_read) on hand-written research-code IGES.

Every IGES file here is generated into ``tmp_path`` by the helpers below
(fixed 80-column S/G/D/P/T records), from B-spline surfaces whose exact
geometry is known, so that each route (OCCT alone, OCCT on the normalised
text, faces built directly) can be compared with the intended surface by an
independent NURBS evaluation (Cox-de Boor in numpy).

What OCCT 7.9.3 alone does with each trait is recorded in ``TRAITS`` (face
count, and the factor by which it scales the coordinates) and checked by
``test_occt_alone_behaviour``, so a change of OCCT's behaviour shows up here.
"""

from __future__ import annotations

import glob
import os
import re

import numpy as np
import pytest

from cadadapt.cad import iges as iges_mod
from cadadapt.cad import iges_read
from cadadapt.cad.kernel import load_fails, silence_messages
from cadadapt.errors import CadReadError, IgesEntityError
from OCP.BRepAdaptor import BRepAdaptor_Surface
from OCP.BRepTools import BRepTools
from OCP.IGESControl import IGESControl_Reader
from OCP.TopAbs import TopAbs_FACE
from OCP.TopExp import TopExp
from OCP.TopoDS import TopoDS
from OCP.TopTools import TopTools_IndexedMapOfShape


# ==========================================================================
# intended surfaces and their independent evaluation
# ==========================================================================

def _surface(p, q, ku, kv, poles, weights=None):
    poles = np.asarray(poles, float)
    nu, nv = poles.shape[:2]
    assert len(ku) == nu + p + 1 and len(kv) == nv + q + 1
    w = np.ones((nu, nv)) if weights is None else np.asarray(weights, float)
    return dict(p=p, q=q, ku=np.asarray(ku, float), kv=np.asarray(kv, float),
                poles=poles, weights=w)


def surf_a():
    """Bicubic, polynomial, interior knots 3 and 4 / 1; u in [2,5],
    v in [-1,3]; integer poles."""
    nu, nv = 6, 5
    P = [[(i, j, (i * j) % 3 - 1) for j in range(nv)] for i in range(nu)]
    return _surface(3, 3, [2, 2, 2, 2, 3, 4, 5, 5, 5, 5],
                    [-1, -1, -1, -1, 1, 3, 3, 3, 3], P)


def surf_b():
    """Biquadratic, rational (integer weights 1..3), interior knot 0;
    u in [-2,1], v in [10,12]."""
    nu, nv = 4, 3
    P = [[(10 + i, 2 * j, (i + j) % 2) for j in range(nv)] for i in range(nu)]
    W = [[1 + (i + 2 * j) % 3 for j in range(nv)] for i in range(nu)]
    return _surface(2, 2, [-2, -2, -2, 0, 1, 1, 1], [10, 10, 10, 12, 12, 12],
                    P, W)


def surf_c():
    """Cubic x quadratic, rational with non-integral reals, a C0 knot in u
    (multiplicity 3) and a non-uniform interior knot in v."""
    nu, nv = 7, 4
    P = [[(0.5 * i - 1.25, 0.75 * j + 0.1 * i, ((i * 7 + j * 3) % 5) * 0.1)
          for j in range(nv)] for i in range(nu)]
    W = [[1.0 + 0.25 * ((i + j) % 3) for j in range(nv)] for i in range(nu)]
    return _surface(3, 2, [0.5, 0.5, 0.5, 0.5, 1.25, 1.25, 1.25, 2, 2, 2, 2],
                    [-3, -3, -3, -2.2, 1.5, 1.5, 1.5], P, W)


def _find_span(knots, p, n, u):
    """Index i with knots[i] <= u < knots[i+1] (last span at the end)."""
    if u >= knots[n + 1]:
        return n
    return int(np.searchsorted(knots, u, side="right") - 1)


def _basis(knots, p, n, u):
    i = _find_span(knots, p, n, u)
    N = np.zeros(p + 1)
    N[0] = 1.0
    left, right = np.zeros(p + 1), np.zeros(p + 1)
    for j in range(1, p + 1):
        left[j] = u - knots[i + 1 - j]
        right[j] = knots[i + j] - u
        saved = 0.0
        for r in range(j):
            tmp = N[r] / (right[r + 1] + left[j - r])
            N[r] = saved + right[r + 1] * tmp
            saved = left[j - r] * tmp
        N[j] = saved
    return i, N


def evaluate(s, u, v, *, transform=None, scale=1.0):
    """Point of the NURBS surface `s` at (u, v) (Piegl & Tiller A4.3)."""
    nu, nv = s["weights"].shape
    iu, Nu = _basis(s["ku"], s["p"], nu - 1, u)
    iv, Nv = _basis(s["kv"], s["q"], nv - 1, v)
    Pw = np.zeros(4)
    for a in range(s["p"] + 1):
        for b in range(s["q"] + 1):
            i, j = iu - s["p"] + a, iv - s["q"] + b
            w = s["weights"][i, j]
            Pw += Nu[a] * Nv[b] * np.r_[s["poles"][i, j] * w, w]
    x = Pw[:3] / Pw[3]
    if transform is not None:
        x = transform[:, :3] @ x + transform[:, 3]
    return x * scale


def _uv_samples(s):
    """Corners, interior knots and generic points of the domain."""
    u0, u1 = s["ku"][s["p"]], s["ku"][-s["p"] - 1]
    v0, v1 = s["kv"][s["q"]], s["kv"][-s["q"] - 1]
    us = sorted({u0, u1, *s["ku"][(s["ku"] > u0) & (s["ku"] < u1)],
                 u0 + 0.123 * (u1 - u0), u0 + 0.618 * (u1 - u0)})
    vs = sorted({v0, v1, *s["kv"][(s["kv"] > v0) & (s["kv"] < v1)],
                 v0 + 0.377 * (v1 - v0), v0 + 0.9 * (v1 - v0)})
    return [(u, v) for u in us for v in vs]


def assert_face_is(face, s, *, transform=None, scale=1.0, rtol=1e-12):
    """The face's surface equals `s` (to `rtol` of the pole extent) at the
    sample points, on the same parameter domain."""
    umin, umax, vmin, vmax = BRepTools.UVBounds_s(face)
    u0, u1 = s["ku"][s["p"]], s["ku"][-s["p"] - 1]
    v0, v1 = s["kv"][s["q"]], s["kv"][-s["q"] - 1]
    assert np.allclose([umin, umax, vmin, vmax], [u0, u1, v0, v1],
                       rtol=0, atol=1e-12 * max(1, abs(u1), abs(v1)))
    ad = BRepAdaptor_Surface(face)
    size = scale * max(1.0, float(np.abs(s["poles"]).max()))
    if transform is not None:
        size += scale * float(np.abs(transform[:, 3]).max())
    for u, v in _uv_samples(s):
        p = ad.Value(u, v)
        got = np.array([p.X(), p.Y(), p.Z()])
        want = evaluate(s, u, v, transform=transform, scale=scale)
        assert np.abs(got - want).max() <= rtol * size, (u, v, got, want)


# ==========================================================================
# hand-written IGES
# ==========================================================================

def fmt_real(x):
    """A real as IGES wants it (always a decimal point)."""
    t = repr(float(x))
    if "e" in t:
        m, e = t.split("e")
        t = (m if "." in m else m + ".") + "E" + e
    return t


def fmt_research(x):
    """What research codes write: integral reals without decimal point."""
    x = float(x)
    return str(int(x)) if x == int(x) else fmt_real(x)


def hollerith(t):
    return f"{len(t)}H{t}"


def params_128(s, num=fmt_real, rational=None):
    """Parameter fields of entity 128 (IGES 5.3): K1 K2 M1 M2 PROP1-5,
    knots S, knots T, weights and poles with the u index fastest, U0 U1 V0
    V1."""
    nu, nv = s["weights"].shape
    if rational is None:
        rational = not np.all(s["weights"] == 1)
    f = [str(x) for x in (128, nu - 1, nv - 1, s["p"], s["q"], 0, 0,
                          0 if rational else 1, 0, 0)]
    f += [num(x) for x in s["ku"]] + [num(x) for x in s["kv"]]
    f += [num(s["weights"][i, j]) for j in range(nv) for i in range(nu)]
    f += [num(c) for j in range(nv) for i in range(nu)
          for c in s["poles"][i, j]]
    f += [num(s["ku"][s["p"]]), num(s["ku"][-s["p"] - 1]),
          num(s["kv"][s["q"]]), num(s["kv"][-s["q"] - 1])]
    return f


def std_global(pd=",", rd=";", unit_flag="2", unit_name="MM"):
    """The 25 usual global parameters, as strings."""
    return [hollerith(pd), hollerith(rd), hollerith("cadadapt-test"),
            hollerith("test.igs"), hollerith("handwritten"),
            hollerith("gen 1.0"), "32", "38", "6", "308", "15",
            hollerith("cadadapt-test"), "1.", unit_flag,
            hollerith(unit_name) if unit_name else "", "1", "0.01",
            hollerith("20240101.120000"), "1.E-06", "20.",
            hollerith("someone"), hollerith("org"), "11", "0",
            hollerith("20240101.120000")]


def _wrap(fields, width, pd, rd):
    lines, cur = [], ""
    for k, t in enumerate(fields):
        t += rd if k == len(fields) - 1 else pd
        if len(cur) + len(t) > width:
            if cur:
                lines.append(cur)
            cur = ""
            while len(t) > width:       # only long Hollerith strings
                lines.append(t[:width])
                t = t[width:]
        cur += t
    if cur:
        lines.append(cur)
    return lines


def ent128(s, num=fmt_real, status="00000000", transform=0):
    return dict(type=128, params=params_128(s, num), status=status,
                transform=transform)


def ent144(k):
    """Trimmed surface of entity index k with its natural boundary."""
    return dict(type=144, params=["144", ("ref", k), "0", "0", "0"])


def build_iges(entities, *, global_fields=None, global_text=None, pd=",",
               rd=";", eol="\n"):
    """Fixed-format IGES text.  Parameter fields ``("ref", k)`` become the DE
    number of entity k."""
    out = []
    start = "hand-written IGES for cadadapt tests"
    out.append(f"{start:<72}S{1:7d}")
    if global_text is not None:
        g = [global_text[i:i + 72] for i in range(0, len(global_text), 72)]
    else:
        g = _wrap(global_fields or std_global(pd, rd), 72, pd, rd)
    out += [f"{t:<72}G{i:7d}" for i, t in enumerate(g, start=1)]
    de = [2 * k + 1 for k in range(len(entities))]
    blocks, ptr = [], 1
    for e in entities:
        toks = [str(de[t[1]]) if isinstance(t, tuple) else t
                for t in e["params"]]
        lines = _wrap(toks, 64, pd, rd)
        blocks.append((ptr, lines))
        ptr += len(lines)
    for k, e in enumerate(entities):
        p0, lines = blocks[k]
        tr = e.get("transform", 0)
        tr = de[tr[1]] if isinstance(tr, tuple) else tr
        st = e.get("status", "00000000")
        out.append(f"{e['type']:8d}{p0:8d}{0:8d}{1:8d}{0:8d}{0:8d}{tr:8d}"
                   f"{0:8d}{st:>8}D{de[k]:7d}")
        out.append(f"{e['type']:8d}{0:8d}{0:8d}{len(lines):8d}{0:8d}"
                   f"{'':8}{'':8}{'':8}{0:8d}D{de[k] + 1:7d}")
    n = 0
    for k, (p0, lines) in enumerate(blocks):
        for t in lines:
            n += 1
            out.append(f"{t:<64}{de[k]:8d}P{n:7d}")
    out.append(f"S{1:7d}G{len(g):7d}D{2 * len(entities):7d}P{n:7d}"
               f"{'':40}T{1:7d}")
    return eol.join(out) + eol


def lowercase_letters(text):
    return "".join(t[:72] + t[72].lower() + t[73:] + "\n"
                   for t in text.splitlines())


def unpadded(text):
    """Records written without padding: S/G data and P data not filled to
    their columns (OCCT then reads nothing)."""
    out = []
    for t in text.splitlines():
        sec = t[72]
        if sec in "SG":
            t = t[:72].rstrip() + t[72:]
        elif sec == "P":
            t = t[:64].rstrip() + " " + t[64:72].strip() + t[72:]
        out.append(t)
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------
# the trait files
# --------------------------------------------------------------------------

def _two(num=fmt_real, status="00000000"):
    return [ent128(surf_a(), num, status), ent128(surf_b(), num, status)]


def _three(num=fmt_real, status="00000000"):
    return _two(num, status) + [ent128(surf_c(), num, status)]


def _g(**changes):
    g = std_global()
    for k, v in changes.items():
        g[int(k[1:]) - 1] = v
    return g


def gen_reference():
    # Reals everywhere; A independent, B physically dependent and used by a
    # 144 with its natural boundary, C independent.
    ents = [ent128(surf_a()), ent128(surf_b(), status="00010000"), ent144(1),
            ent128(surf_c())]
    return build_iges(ents)


def gen_integers():
    return build_iges(_three(fmt_research))


def gen_integers_144():
    ents = [ent128(surf_a(), fmt_research, "00010000"), ent144(0),
            ent128(surf_b(), fmt_research, "00010000"), ent144(2)]
    return build_iges(ents)


def gen_raw_dependent():
    # Raw 128s marked physically dependent but used by nothing.
    return build_iges(_three(status="00010000"))


def gen_raw_blanked():
    return build_iges(_three(status="01010000"))


def gen_empty_global():
    return build_iges(_three(), global_text="")


def gen_minimal_global():
    return build_iges(_three(), global_text=",,;")


def gen_semicolon_global():
    return build_iges(_three(), global_text=";")


def gen_no_delimiter_fields():
    return build_iges(_three(), global_fields=std_global()[2:])


def gen_wrong_declared_delimiters():
    g = std_global("/", "#")     # declared, but ',' and ';' are used
    return build_iges(_three(), global_fields=g)


def gen_hollerith_short_count():
    return build_iges(_three(), global_fields=_g(g15="5HMM"))


def gen_hollerith_long_count():
    return build_iges(_three(), global_fields=_g(g3="20Hcadadapt-test"))


def gen_truncated_global():
    return build_iges(_three(), global_fields=std_global()[:12])


def gen_empty_unit_fields():
    return build_iges(_three(), global_fields=_g(g13="", g14="", g19=""))


def gen_custom_delimiters():
    return build_iges(_three(), pd="/", rd="#")


def gen_inches():
    return build_iges(_three(), global_fields=_g(g14="1", g15="2HIN"))


def gen_lowercase():
    return lowercase_letters(build_iges(_three()))


def gen_unpadded():
    return unpadded(build_iges(_three()))


def gen_crlf():
    return build_iges(_three(), eol="\r\n")


def gen_combo_int_raw_empty_global():
    return build_iges(_three(fmt_research, "00010000"), global_text="")


def gen_combo_everything():
    g = _g(g15="7HMM")
    text = build_iges(_three(fmt_research, "01010000"), global_fields=g)
    return unpadded(lowercase_letters(text))


# name: (generator, surfaces in file order, OCCT-alone faces, OCCT-alone
#        scale, tolerant scale)
# OCCT 7.9.3 alone, as measured:
TRAITS = {
    # correct file: all faces, no scaling
    "reference": (gen_reference, "abc", 3, 1.0, 1.0),
    # integers in 128 real fields: OCCT reads them correctly
    "integers": (gen_integers, "abc", 3, 1.0, 1.0),
    "integers_144": (gen_integers_144, "ab", 2, 1.0, 1.0),
    # raw 128s (dependent/blanked, used by nothing): transferred as roots
    "raw_dependent": (gen_raw_dependent, "abc", 3, 1.0, 1.0),
    "raw_blanked": (gen_raw_blanked, "abc", 3, 1.0, 1.0),
    # empty / ",,;" / cut-short global: all faces, but inch assumed: x25.4
    "empty_global": (gen_empty_global, "abc", 3, 25.4, 1.0),
    "minimal_global": (gen_minimal_global, "abc", 3, 25.4, 1.0),
    "truncated_global": (gen_truncated_global, "abc", 3, 25.4, 1.0),
    # global ";" only, delimiter fields missing, or declared delimiters not
    # used: RetDone, 3 roots, 0 faces -- the silent empty model
    "semicolon_global": (gen_semicolon_global, "abc", 0, None, 1.0),
    "no_delimiter_fields": (gen_no_delimiter_fields, "abc", 0, None, 1.0),
    "wrong_declared_delimiters": (gen_wrong_declared_delimiters, "abc", 0,
                                  None, 1.0),
    # Hollerith count too short: harmless here; too long: the following
    # fields shift and the units are lost (x25.4)
    "hollerith_short_count": (gen_hollerith_short_count, "abc", 3, 1.0, 1.0),
    "hollerith_long_count": (gen_hollerith_long_count, "abc", 3, 25.4, 1.0),
    # empty units flag / scale / resolution: units taken from the name (MM)
    "empty_unit_fields": (gen_empty_unit_fields, "abc", 3, 1.0, 1.0),
    # declared non-default delimiters: read correctly
    "custom_delimiters": (gen_custom_delimiters, "abc", 3, 1.0, 1.0),
    # inch file: both scale by 25.4 (the file says so)
    "inches": (gen_inches, "abc", 3, 25.4, 25.4),
    # lowercase section letters: RetError, 0 faces
    "lowercase": (gen_lowercase, "abc", 0, None, 1.0),
    # records not padded to their columns: RetDone, 0 faces
    "unpadded": (gen_unpadded, "abc", 0, None, 1.0),
    # CRLF: fine
    "crlf": (gen_crlf, "abc", 3, 1.0, 1.0),
    # combinations
    "combo_int_raw_empty_global": (gen_combo_int_raw_empty_global, "abc", 3,
                                   25.4, 1.0),
    "combo_everything": (gen_combo_everything, "abc", 0, None, 1.0),
}

SURF = {"a": surf_a, "b": surf_b, "c": surf_c}


def write(tmp_path, name, text):
    path = tmp_path / f"{name}.igs"
    path.write_bytes(text.encode("ascii"))
    return path


def occt_faces(path):
    """Faces OCCT alone gives (IndexedMap order), [] if ReadFile fails."""
    r = IGESControl_Reader()
    silence_messages()
    if int(r.ReadFile(str(path))) != 1:      # IFSelect_RetDone
        return []
    r.TransferRoots()
    shape = r.OneShape()
    return faces_of(shape)


def faces_of(shape):
    m = TopTools_IndexedMapOfShape()
    if not shape.IsNull():
        TopExp.MapShapes_s(shape, TopAbs_FACE, m)
    return [TopoDS.Face_s(m.FindKey(i)) for i in range(1, m.Extent() + 1)]


# ==========================================================================
# tests
# ==========================================================================

def test_parser_reads_reference(tmp_path):
    path = write(tmp_path, "ref", gen_reference())
    iges = iges_mod.parse_iges(path)
    assert iges.issues == [] and iges.cosmetic == []
    assert [e.entity_type for e in iges.entities] == [128, 128, 144, 128]
    assert [e.de for e in iges.entities] == [1, 3, 5, 7]
    assert iges.entities[1].subordinate == 1
    assert iges.units_flag == 2 and iges.unit_mm == 1.0
    assert (iges.param_delimiter, iges.record_delimiter) == (",", ";")
    assert iges.global_params[2] == "cadadapt-test"
    assert iges_mod.expected_face_count(iges) == 3
    assert [e.de for e in iges_mod.face_entities(iges)] == [1, 5, 7]

    surfs = iges_mod.bspline_surfaces(iges)
    assert [s["de"] for s in surfs] == [1, 3, 7]
    assert surfs[1]["used_by"] == [5] and not surfs[1]["independent"]
    for s, want in zip(surfs, (surf_a(), surf_b(), surf_c())):
        assert s["degrees"] == (want["p"], want["q"])
        assert np.array_equal(s["knots_u"], want["ku"])
        assert np.array_equal(s["knots_v"], want["kv"])
        assert np.array_equal(s["poles"], want["poles"])
        assert np.array_equal(s["weights"], want["weights"])
        p, q = want["p"], want["q"]
        assert s["range"] == (want["ku"][p], want["ku"][-p - 1],
                              want["kv"][q], want["kv"][-q - 1])
        assert s["periodic"] == (False, False)
        assert s["transform"] is None and s["integer_reals"] == 0
    assert [s["rational"] for s in surfs] == [False, True, True]
    # The DE line of entity 3 is file line 1 (S) + 3 (G) + 3.
    n_g = iges.counts["G"]
    assert surfs[1]["line"] == 1 + n_g + 3


def test_occt_reads_reference_as_intended(tmp_path):
    """OCCT's own reading of the reference equals the intended surfaces: this
    pins the pole order (u index fastest) and the evaluator used below."""
    faces = occt_faces(write(tmp_path, "ref", gen_reference()))
    assert len(faces) == 3
    for f, s in zip(faces, (surf_a(), surf_b(), surf_c())):
        assert_face_is(f, s)


@pytest.mark.parametrize("name", sorted(TRAITS))
def test_occt_alone_behaviour(tmp_path, name):
    """What OCCT 7.9.3 does without help (documented in TRAITS)."""
    gen, letters, n_faces, scale, _ = TRAITS[name]
    faces = occt_faces(write(tmp_path, name, gen()))
    assert len(faces) == n_faces
    if n_faces:
        for f, k in zip(faces, letters):
            assert_face_is(f, SURF[k](), scale=scale, rtol=1e-11)


@pytest.mark.parametrize("name", sorted(TRAITS))
def test_tolerant_read_gives_every_surface(tmp_path, name):
    gen, letters, _, _, scale = TRAITS[name]
    path = write(tmp_path, name, gen())
    shape, report = iges_read.read_iges_tolerant(path)
    faces = faces_of(shape)
    iges = iges_mod.parse_iges(path)
    n128 = sum(e.entity_type == 128 for e in iges.entities)
    assert len(faces) == n128 == len(letters) == report["faces"]
    assert report["expected_faces"] == n128
    for f, k in zip(faces, letters):
        assert_face_is(f, SURF[k](), scale=scale)


@pytest.mark.parametrize("name", sorted(TRAITS))
def test_normalised_text_read_by_occt(tmp_path, name):
    gen, letters, _, _, scale = TRAITS[name]
    text = iges_mod.normalise_iges(write(tmp_path, name, gen()))
    assert all(len(t) == 80 for t in text.splitlines())
    norm = write(tmp_path, name + "_norm", text)
    again = iges_mod.parse_iges(norm)
    assert again.issues == [] and again.cosmetic == []
    # OCCT's load check (which the CAD loader enforces) finds no fault.
    reader = IGESControl_Reader()
    silence_messages()
    assert int(reader.ReadFile(str(norm))) == 1
    assert load_fails(reader) == []
    # Every real of a 128 now has a decimal point or an exponent.
    for s in iges_mod.bspline_surfaces(again):
        assert s["integer_reals"] == 0
    assert iges_mod.normalise_iges(norm) == text          # idempotent
    faces = occt_faces(norm)
    assert len(faces) == len(letters)
    for f, k in zip(faces, letters):
        assert_face_is(f, SURF[k](), scale=scale)


@pytest.mark.parametrize("name", sorted(TRAITS))
def test_faces_built_directly(tmp_path, name):
    gen, letters, _, _, scale = TRAITS[name]
    iges = iges_mod.parse_iges(write(tmp_path, name, gen()))
    surfs = iges_mod.bspline_surfaces(iges)
    faces = iges_read.build_occt_faces(surfs, scale=iges.unit_mm or 1.0)
    assert len(faces) == len(letters)
    for f, k in zip(faces, letters):
        assert_face_is(f, SURF[k](), scale=scale)


def test_transform_applied_like_occt(tmp_path):
    # 124: rotation by 90 degrees about z, then translation (1, 2, 3).
    t = ["124", "0.", "-1.", "0.", "1.", "1.", "0.", "0.", "2.", "0.", "0.",
         "1.", "3."]
    ents = [dict(type=124, params=t), ent128(surf_a(), transform=("ref", 0)),
            ent128(surf_b())]
    path = write(tmp_path, "tr", build_iges(ents))
    m = np.array([[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3]], float)
    surfs = iges_mod.bspline_surfaces(iges_mod.parse_iges(path))
    assert np.array_equal(surfs[0]["transform"], m)
    assert iges_mod.expected_face_count(iges_mod.parse_iges(path)) == 2
    for faces in (occt_faces(path), iges_read.build_occt_faces(surfs),
                  faces_of(iges_read.read_iges_tolerant(path)[0])):
        assert len(faces) == 2
        assert_face_is(faces[0], surf_a(), transform=m)
        assert_face_is(faces[1], surf_b())


def _trimmed_file():
    """B under a 144 whose outer boundary is a 142 over a 102 of four 110
    lines in parameter space, plus raw A."""
    def line(a, b):
        return dict(type=110, status="00010500",
                    params=["110"] + [fmt_real(x) for x in (*a, 0, *b, 0)])
    u0, u1, v0, v1 = -2.0, 1.0, 10.0, 12.0
    ents = [ent128(surf_b(), status="00010000"),
            line((u0, v0), (u1, v0)), line((u1, v0), (u1, v1)),
            line((u1, v1), (u0, v1)), line((u0, v1), (u0, v0)),
            dict(type=102, status="00010500",
                 params=["102", "4", ("ref", 1), ("ref", 2), ("ref", 3),
                         ("ref", 4)]),
            dict(type=142, status="00010500",
                 params=["142", "1", ("ref", 0), ("ref", 5), "0", "1"]),
            dict(type=144, params=["144", ("ref", 0), "1", "0", ("ref", 6)]),
            ent128(surf_a())]
    return build_iges(ents)


def test_trimmed_surface_counts_once(tmp_path):
    path = write(tmp_path, "trim", _trimmed_file())
    iges = iges_mod.parse_iges(path)
    assert [e.entity_type for e in iges_mod.face_entities(iges)] == [144, 128]
    shape, report = iges_read.read_iges_tolerant(path)
    faces = faces_of(shape)
    assert report["route"] == "occt" and len(faces) == 2
    assert_face_is(faces[0], surf_b())
    assert_face_is(faces[1], surf_a())


def test_entity_by_entity_route_gives_every_face(tmp_path):
    """The last route of the tolerant read transfers each face entity on its
    own (real OCCT), in face_entities order, before building any directly."""
    path = write(tmp_path, "ref", gen_reference())
    iges = iges_mod.parse_iges(path)
    report = {"rebuilt": []}
    shape = iges_read._rebuild(iges, iges_mod.bspline_surfaces(iges), iges_mod.face_entities(iges),
                               str(path), report)
    faces = faces_of(shape)
    assert report["rebuilt"] == [] and len(faces) == 3
    for f, s in zip(faces, (surf_a(), surf_b(), surf_c())):
        assert_face_is(f, s)


# --------------------------------------------------------------------------
# malformed entities and truncated files
# --------------------------------------------------------------------------

def _malformed(kind):
    """(text, index of the broken parameter) for a broken 128 (entity 1)."""
    e = ent128(surf_a())
    p = e["params"]
    if kind == "too_few_values":
        e["params"] = p[:-10] + p[-4:]
        bad = len(e["params"]) - 1
    elif kind == "K1_too_large":
        p[1] = "6"
        bad = len(p) - 1
    elif kind == "K1_too_small":
        p[1] = "4"
        bad = None
    elif kind == "garbage_knot":
        p[12] = "1.2.3"
        bad = 12
    elif kind == "decreasing_knots":
        p[13], p[14] = "4.5", "3.5"
        bad = 14
    elif kind == "zero_weight":
        p[10 + 10 + 9 + 7] = "0."
        bad = 10 + 10 + 9 + 7
    elif kind == "degree_zero":
        p[3] = "0"
        bad = 3
    elif kind == "range_outside_knots":
        p[-4] = "1.5"
        bad = len(p) - 4
    return build_iges([ent128(surf_b()), e]), bad


def _file_line_of_param(text, de, index):
    """File line on which parameter `index` of entity `de` starts."""
    lines = text.splitlines()
    own = [(n, t) for n, t in enumerate(lines, start=1)
           if t[72] == "P" and int(t[64:72]) == de]
    data = "".join(t[:64] for _, t in own)
    k = [m.end() for m in re.finditer(",", data)][index - 1]
    return own[k // 64][0]


@pytest.mark.parametrize("kind", ["too_few_values", "K1_too_large",
                                  "K1_too_small", "garbage_knot",
                                  "decreasing_knots", "zero_weight",
                                  "degree_zero", "range_outside_knots"])
def test_malformed_128_names_entity_and_line(tmp_path, kind):
    text, bad = _malformed(kind)
    path = write(tmp_path, kind, text)
    iges = iges_mod.parse_iges(path)          # the file structure is fine
    with pytest.raises(IgesEntityError) as exc:
        iges_mod.bspline_surfaces(iges)
    err = exc.value
    msg = str(err)
    assert err.entity_type == 128 and "entity 128" in msg
    assert err.directory_line == 3 and "DE 3" in msg
    assert f"file line {err.line}" in msg
    if bad is not None:
        assert err.line == _file_line_of_param(text, 3, bad)
    # And the tolerant reader refuses the file rather than dropping the face
    # (OCCT alone silently gives one face of two).
    with pytest.raises(IgesEntityError):
        iges_read.read_iges_tolerant(path)
    with pytest.raises(IgesEntityError):
        iges_mod.normalise_iges(path)


def test_occt_alone_drops_malformed_128_silently(tmp_path):
    text, _ = _malformed("too_few_values")
    assert len(occt_faces(write(tmp_path, "bad", text))) == 1


def test_malformed_directory_entry(tmp_path):
    lines = build_iges(_two()).splitlines()
    i = next(k for k, t in enumerate(lines) if t[72] == "D") + 2
    lines[i] = lines[i][:8] + "     abc" + lines[i][16:]
    path = write(tmp_path, "bad_de", "\n".join(lines) + "\n")
    with pytest.raises(IgesEntityError) as exc:
        iges_mod.parse_iges(path)
    assert "128" in str(exc.value) and f"file line {i + 1}" in str(exc.value)
    assert exc.value.line == i + 1


def test_unterminated_parameter_data(tmp_path):
    text = build_iges(_two())
    text = text.replace("3.0;", "3.0,", 1)     # end of entity 1's data
    path = write(tmp_path, "unterminated", text)
    with pytest.raises(IgesEntityError) as exc:
        iges_mod.parse_iges(path)
    assert "128" in str(exc.value) and "record delimiter" in str(exc.value)


def _truncated(kind):
    lines = build_iges(_two()).splitlines()
    p_idx = [k for k, t in enumerate(lines) if t[72] == "P"]
    if kind == "no_T":
        return lines[:-1]
    if kind == "cut_in_P_no_T":
        return lines[:p_idx[-3]]
    if kind == "cut_in_P_with_T":
        return lines[:p_idx[-3]] + [lines[-1]]
    if kind == "T_counts_wrong":
        return lines[:-1] + [lines[-1].replace("P" + lines[-1][25:32],
                                               "P     99")]
    if kind == "odd_D_lines":
        d = [k for k, t in enumerate(lines) if t[72] == "D"]
        out = lines[:d[-1]] + lines[d[-1] + 1:]
        return out[:-1] + [out[-1].replace("D      4", "D      3")]
    if kind == "P_fewer_than_DE_says":
        d2 = [k for k, t in enumerate(lines) if t[72] == "D"][3]
        out = list(lines)
        out[d2] = out[d2][:24] + f"{9:8d}" + out[d2][32:]
        return out
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["no_T", "cut_in_P_no_T", "cut_in_P_with_T",
                                  "T_counts_wrong", "odd_D_lines",
                                  "P_fewer_than_DE_says"])
def test_truncated_file(tmp_path, kind):
    path = write(tmp_path, kind, "\n".join(_truncated(kind)) + "\n")
    with pytest.raises(CadReadError) as exc:
        iges_mod.parse_iges(path)
    assert "truncated" in str(exc.value) and str(path) in str(exc.value)


def test_occt_alone_reads_truncated_file_partially(tmp_path):
    # The silent failure the parser exists to catch: one face of two.
    path = write(tmp_path, "cut", "\n".join(_truncated("cut_in_P_with_T"))
                 + "\n")
    assert len(occt_faces(path)) == 1


@pytest.mark.parametrize("content", [b"", b"   \n\n",
                                     b"ISO-10303-21;\nHEADER;\n",
                                     b"solid x\nendsolid x\n"])
def test_not_iges(tmp_path, content):
    path = tmp_path / "x.igs"
    path.write_bytes(content)
    with pytest.raises(CadReadError):
        iges_mod.parse_iges(path)


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError):
        iges_mod.parse_iges(tmp_path / "nope.igs")


def test_no_surface_is_an_error(tmp_path):
    line = dict(type=110, params=["110", "0.", "0.", "0.", "1.", "0.", "0."])
    path = write(tmp_path, "lines", build_iges([line]))
    assert iges_mod.expected_face_count(iges_mod.parse_iges(path)) == 0
    with pytest.raises(CadReadError) as exc:
        iges_read.read_iges_tolerant(path)
    assert "no surface" in str(exc.value)


# --------------------------------------------------------------------------
# tolerated oddities of the fixed format
# --------------------------------------------------------------------------

def test_records_with_tabs_and_blank_lines(tmp_path):
    text = build_iges(_two())
    # Tabs that expand (8 columns) to the spaces they replace.
    text = "\n".join(t[:40] + "\t\t\t" + t[64:] if t[72] == "D" and
                     t[40:64] == " " * 24 else t
                     for t in text.splitlines()) + "\n\n\n"
    path = write(tmp_path, "tabs", text)
    iges = iges_mod.parse_iges(path)
    assert len(iges_mod.bspline_surfaces(iges)) == 2
    assert any("tab" in m for m in iges.issues)
    faces = faces_of(iges_read.read_iges_tolerant(path)[0])
    assert len(faces) == 2
    assert_face_is(faces[0], surf_a())


def test_hollerith_recovery_in_global(tmp_path):
    iges = iges_mod.parse_iges(write(tmp_path, "h",
                                     gen_hollerith_long_count()))
    assert iges.global_params[2] == "cadadapt-test"
    assert iges.global_params[3] == "test.igs"
    assert iges.units_flag == 2
    assert any("Hollerith" in m for m in iges.issues)


def test_missing_units_become_model_units(tmp_path):
    """With no units in the file, the normalised global says MM (OCCT's
    unit), so coordinates are read as written; a recoverable unit is kept."""
    text = iges_mod.normalise_iges(write(tmp_path, "e", gen_empty_global()))
    g = iges_mod.parse_iges(write(tmp_path, "e2", text))
    assert g.units_flag == 2 and g.global_params[14] == "MM"
    text = iges_mod.normalise_iges(write(tmp_path, "i", gen_inches()))
    g = iges_mod.parse_iges(write(tmp_path, "i2", text))
    assert g.units_flag == 1


# --------------------------------------------------------------------------
# the real files in /work/shared/cad
# --------------------------------------------------------------------------

SHARED = sorted(glob.glob("/work/shared/cad/*.igs")
                + glob.glob("/work/shared/cad/*.iges")
                + glob.glob("/work/shared/cad/*.IGS")
                + glob.glob("/work/shared/cad/*.IGES"))


@pytest.mark.skipif(not SHARED, reason="/work/shared/cad absent")
@pytest.mark.parametrize("path", SHARED, ids=os.path.basename)
def test_real_files(tmp_path, path):
    iges = iges_mod.parse_iges(path)
    surfs = iges_mod.bspline_surfaces(iges)
    # The 128 count agrees with a plain scan of the directory section.
    with open(path, "rb") as fh:
        d = [t for t in fh.read().decode("latin-1").splitlines()
             if len(t) >= 73 and t[72] == "D"]
    n128 = sum(int(t[:8]) == 128 for t in d[::2])
    assert len(surfs) == n128
    assert all(s["weights"].shape == s["poles"].shape[:2] for s in surfs)
    # OCCT alone gives exactly the faces the rule expects, and so does the
    # tolerant reader.
    expected = iges_mod.expected_face_count(iges)
    assert len(occt_faces(path)) == expected
    shape, report = iges_read.read_iges_tolerant(path)
    assert len(faces_of(shape)) == expected and report["route"] == "occt"
    # Normalising is lossless for OCCT: same face count, same surfaces.
    norm = write(tmp_path, "norm", iges_mod.normalise_iges(iges))
    assert iges_mod.parse_iges(norm).issues == []
    f0, f1 = occt_faces(path), occt_faces(norm)
    assert len(f1) == len(f0)
    for a, b in zip(f0, f1):
        ua = BRepTools.UVBounds_s(a)
        assert np.allclose(ua, BRepTools.UVBounds_s(b), rtol=0, atol=1e-12)
        sa, sb = BRepAdaptor_Surface(a), BRepAdaptor_Surface(b)
        for s, t in ((0.2, 0.3), (0.5, 0.5), (0.9, 0.7)):
            u = ua[0] + s * (ua[1] - ua[0])
            v = ua[2] + t * (ua[3] - ua[2])
            pa, pb = sa.Value(u, v), sb.Value(u, v)
            assert pa.Distance(pb) <= 1e-12 * max(1.0, abs(pa.X()),
                                                  abs(pa.Y()), abs(pa.Z()))


# --------------------------------------------------------------------------
# OCCT settings and load check (documentation of OCCT 7.9.3's behaviour)
# --------------------------------------------------------------------------

def test_occt_load_check_rejects_odd_globals(tmp_path):
    """OCCT's load check reports global-section faults (entity number 0) for
    an empty global section, which a loader enforcing the check refuses;
    the normalised text has none."""
    path = write(tmp_path, "e", gen_empty_global())
    reader = IGESControl_Reader()
    silence_messages()
    reader.ReadFile(str(path))
    fails = load_fails(reader)
    assert fails and all(n == 0 for n, _ in fails)
    assert any("Global Section" in m for _, m in fails)
    # Integers in 128 real fields are no fault for OCCT.
    reader = IGESControl_Reader()
    silence_messages()
    reader.ReadFile(str(write(tmp_path, "i", gen_integers())))
    assert load_fails(reader) == []


def test_occt_onlyvisible_drops_blanked_surfaces(tmp_path):
    """read.iges.onlyvisible = 1 makes OCCT skip blanked 128s (0 faces,
    status still RetDone); the expected face count assumes the default 0."""
    from OCP.Interface import Interface_Static
    path = write(tmp_path, "b", gen_raw_blanked())
    IGESControl_Reader()                    # registers the IGES statics
    old = Interface_Static.IVal_s("read.iges.onlyvisible")
    assert old == 0
    try:
        Interface_Static.SetIVal_s("read.iges.onlyvisible", 1)
        assert len(occt_faces(path)) == 0
    finally:
        Interface_Static.SetIVal_s("read.iges.onlyvisible", old)
    assert len(occt_faces(path)) == 3
    assert iges_mod.expected_face_count(iges_mod.parse_iges(path)) == 3


@pytest.mark.parametrize("continuity", [0, 1, 2])
def test_occt_bspline_continuity_does_not_split(tmp_path, continuity):
    """read.iges.bspline.continuity leaves untrimmed 128 faces (including
    the C0 surface C) as they are."""
    from OCP.Interface import Interface_Static
    path = write(tmp_path, "r", gen_reference())
    IGESControl_Reader()
    old = Interface_Static.IVal_s("read.iges.bspline.continuity")
    try:
        Interface_Static.SetIVal_s("read.iges.bspline.continuity", continuity)
        faces = occt_faces(path)
    finally:
        Interface_Static.SetIVal_s("read.iges.bspline.continuity", old)
    assert len(faces) == 3
    for f, s in zip(faces, (surf_a(), surf_b(), surf_c())):
        assert_face_is(f, s)


# --------------------------------------------------------------------------
# property: parse and normalise keep every value exactly
# --------------------------------------------------------------------------

hyp = pytest.importorskip("hypothesis")
st = hyp.strategies


@st.composite
def random_surface(draw):
    p, q = draw(st.integers(1, 3)), draw(st.integers(1, 3))
    nu, nv = draw(st.integers(p + 1, p + 4)), draw(st.integers(q + 1, q + 4))
    finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)

    def knots(deg, n):
        a = draw(finite)
        steps = draw(st.lists(st.floats(1e-3, 1e3), min_size=n - deg,
                              max_size=n - deg))
        inner = list(np.cumsum([a] + steps))
        return [inner[0]] * deg + inner + [inner[-1]] * deg

    poles = np.array(draw(st.lists(finite, min_size=3 * nu * nv,
                                   max_size=3 * nu * nv))).reshape(nu, nv, 3)
    w = np.array(draw(st.lists(st.floats(1e-3, 1e3), min_size=nu * nv,
                               max_size=nu * nv))).reshape(nu, nv)
    return _surface(p, q, knots(p, nu), knots(q, nv), poles, w)


@hyp.settings(max_examples=40, deadline=None,
              suppress_health_check=[hyp.HealthCheck.function_scoped_fixture])
@hyp.given(surfs=st.lists(random_surface(), min_size=1, max_size=3),
           research=st.booleans(), empty_global=st.booleans())
def test_roundtrip_exact(tmp_path, surfs, research, empty_global):
    num = fmt_research if research else fmt_real
    text = build_iges([ent128(s, num) for s in surfs],
                      global_text="" if empty_global else None)
    path = write(tmp_path, "rt", text)
    for src in (path, write(tmp_path, "rt_norm",
                            iges_mod.normalise_iges(path))):
        got = iges_mod.bspline_surfaces(iges_mod.parse_iges(src))
        assert len(got) == len(surfs)
        for g, s in zip(got, surfs):
            assert np.array_equal(g["knots_u"], s["ku"])
            assert np.array_equal(g["knots_v"], s["kv"])
            assert np.array_equal(g["poles"], s["poles"])
            assert np.array_equal(g["weights"], s["weights"])
