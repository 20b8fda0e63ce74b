"""Tolerant reading of IGES files written by research codes.

OCCT's IGES reader (``IGESControl_Reader``) is lenient about some defects and
silently wrong about others.  What OCCT 7.9.3 does, measured on hand-written
files (see ``tests/test_iges_tolerant.py``):

* integers where entity 128 has reals (``0,0,0,0,1,1,1,1`` knots, weights
  ``1``): read correctly, all faces;
* raw 128 surfaces referenced by no 143/144, whatever their status
  (independent, physically or logically dependent, blanked): every one is a
  transfer root (``NbRootsForTransfer``) and becomes a face;
* an empty global section, ``,,;``, or a global section cut short before the
  units flag: read, but the IGES default unit (inch) is applied, so every
  coordinate comes out multiplied by 25.4 -- silently;
* a global section whose delimiter fields are missing, or that declares
  delimiters the parameter section does not use, or that is only ``;``:
  ``RetDone``, every root found, **0 faces** -- the silent empty model;
* a Hollerith string with a wrong count in the global section: read, but the
  fields after it shift, so the units may be lost (x25.4) -- silently;
* lowercase section letters: ``RetError``, 0 faces; S/G/P records whose
  data is not padded to its columns: ``RetDone``, 0 faces;
* a malformed 128 (too few values, wrong K1, garbage, decreasing knots) or a
  parameter section cut short: that entity is dropped, the rest is read,
  ``RetDone`` -- silently one face short;
* missing T section, wrong T counts, wrong DE parameter-line counts, CRLF,
  blank lines: ignored, all faces;
* OCCT's load check (``reader.WS().ModelCheckList()``) reports faults of
  entity 0 ("Global Section : Incorrect number of parameters", "Incorrect
  Date Format", ...) for every odd global section above, and entity faults
  for some malformed 128s (not for garbage or decreasing knots); integers
  in 128 real fields raise no fault;
* ``read.iges.onlyvisible`` = 1 drops blanked entities (default 0);
* ``read.iges.bspline.continuity`` (0, 1 default, 2) and
  ``read.surfacecurve.mode`` change neither the face count nor the
  B-spline data of untrimmed 128 faces (C0 surfaces are not split).

This module therefore parses the file itself (pure Python + numpy, no OCP at
import time), rejects malformed or truncated files with an error naming the
entity and line, rewrites odd files into a clean form OCCT reads faithfully
(:func:`normalise_iges`), and gives the B-spline surfaces exactly enough to
build their faces directly as a last resort.  The OCCT side is in
:mod:`cadadapt.cad.iges_read`: :func:`~cadadapt.cad.iges_read.read_iges_tolerant`
chains these steps with OCCT's reader, and
:func:`~cadadapt.cad.iges_read.build_occt_faces` builds those faces.  The CAD
loader parses a file here once and hands the parse to it.

Conventions
-----------
*DE number* (``de``) is the sequence number of an entity's first directory
line (1, 3, 5, ...), which is what parameter data uses as a pointer.  *File
line* numbers are 1-based line numbers in the file as given (what an editor
shows).  Error messages name both.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import re

import numpy as np

from cadadapt.errors import CadReadError, IgesEntityError, InputFileNotFound

__all__ = [
    "IgesEntity",
    "IgesFile",
    "parse_iges",
    "bspline_surfaces",
    "face_entities",
    "expected_face_count",
    "normalise_iges",
    "natural_128",
    "raise_load_fail",
    "UNIT_MM",
]

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------
# constants from the IGES 5.3 specification
# --------------------------------------------------------------------------

#: Length of one unit (units flag of global parameter 14) in millimetres.
UNIT_MM = {1: 25.4, 2: 1.0, 4: 304.8, 5: 1609344.0, 6: 1000.0, 7: 1.0e6,
           8: 0.0254, 9: 0.001, 10: 10.0, 11: 2.54e-5}
# Canonical unit names (global parameter 15) per flag, and the names accepted
# when the flag is 3 ("see parameter 15") or missing.
_UNIT_NAME = {1: "INCH", 2: "MM", 4: "FT", 5: "MI", 6: "M", 7: "KM",
              8: "MIL", 9: "UM", 10: "CM", 11: "UIN"}
_NAME_UNIT = {"IN": 1, "INCH": 1, "MM": 2, "FT": 4, "MI": 5, "M": 6,
              "KM": 7, "MIL": 8, "UM": 9, "MICRON": 9, "CM": 10, "UIN": 11}

# Surface entity types OCCT turns into a face when nothing consumes them.
# 108 (plane) only in its bounded forms: form 0 is an unbounded plane.
_SURFACE_TYPES = {108, 114, 118, 120, 122, 128, 140, 190, 192, 194, 196, 198}
# Entities that are a face by themselves.
_FACE_TYPES = {143, 144, 510}
# Where a consumer keeps its surface pointer (index into the parameter list,
# index 0 being the entity type itself).
_SURFACE_POINTER = {140: 5, 141: 3, 142: 2, 143: 2, 144: 1, 510: 1}

_SECTIONS = "SGDPT"
_DEFAULT_PD, _DEFAULT_RD = ",", ";"


# --------------------------------------------------------------------------
# data model
# --------------------------------------------------------------------------

class _Hollerith(str):
    """A parameter that was a Hollerith string (``nH...``) in the file."""


@dataclasses.dataclass
class _Line:
    """One record: its section letter, sequence number and data columns."""

    section: str
    seq: int
    data: str          # columns 1-72 (padded to 72; a P record not in
                       # fixed columns may run longer, see _read_records)
    file_line: int     # 1-based line number in the file


@dataclasses.dataclass
class IgesEntity:
    """One entity: its directory entry and its parameter data.

    Attributes
    ----------
    de : int
        DE number (sequence number of the first directory line).
    entity_type, form : int
        Entity type number and form number.
    param_pointer, param_line_count : int
        As written in the directory entry (fields 2 and 14).
    transform : int
        DE number of the 124 transformation matrix (field 7), 0 if none.
    status : str
        The 8-digit status number; see :attr:`blank`, :attr:`subordinate`,
        :attr:`use`, :attr:`hierarchy`.
    label : str
        Entity label (field 18).
    fields : tuple
        The 18 directory fields other than the two sequence numbers (DE
        fields 1-9 and 11-19), integers with blank read as 0, except the
        status, the two reserved fields and the label, kept as text.
    file_line : int
        File line of the first directory line.
    params : list
        Parameter values as strings, the entity type first; Hollerith strings
        are :class:`str` subclasses, empty (defaulted) fields are ``''``.
    param_file_lines : list of int
        File line on which each parameter starts (same length as
        :attr:`params`).
    param_seqs : list of int
        P sequence number on which each parameter starts.
    """

    de: int
    entity_type: int
    form: int
    param_pointer: int
    param_line_count: int
    transform: int
    status: str
    label: str
    fields: tuple
    file_line: int
    params: list = dataclasses.field(default_factory=list)
    param_file_lines: list = dataclasses.field(default_factory=list)
    param_seqs: list = dataclasses.field(default_factory=list)

    @property
    def blank(self) -> int:
        """Blank status: 0 visible, 1 blanked."""
        return int(self.status[0:2])

    @property
    def subordinate(self) -> int:
        """Subordinate switch: 0 independent, 1 physically, 2 logically
        dependent, 3 both."""
        return int(self.status[2:4])

    @property
    def use(self) -> int:
        """Entity use flag (0 geometry, 5 2-D parametric, ...)."""
        return int(self.status[4:6])

    @property
    def hierarchy(self) -> int:
        """Hierarchy flag."""
        return int(self.status[6:8])

    @property
    def first_param_line(self) -> int:
        """File line of the first parameter line (0 if there is none)."""
        return self.param_file_lines[0] if self.param_file_lines else 0

    def describe(self) -> str:
        """``'entity 128 (DE 3, file line 12)'`` for messages."""
        return (f"entity {self.entity_type} (DE {self.de}, "
                f"file line {self.file_line})")


@dataclasses.dataclass
class IgesFile:
    """A parsed IGES file.

    Attributes
    ----------
    path : str
        The file read.
    start : str
        Text of the start (S) section.
    global_params : list
        Parameters of the global section as written (strings, Hollerith
        strings as :class:`str` subclasses, missing fields absent).
    param_delimiter, record_delimiter : str
        Delimiters actually used by the parameter section (which may differ
        from what the global section declares; see :attr:`issues`).
    units_flag : int or None
        Units flag recovered from global parameters 14/15, ``None`` when the
        file does not say (OCCT then assumes inches, the IGES default).
    model_scale : float
        Global parameter 13 (1.0 when missing).
    resolution : float or None
        Global parameter 19.
    entities : list of IgesEntity
        In directory order.
    counts : dict
        Number of records per section as found, keys ``'S' 'G' 'D' 'P'``.
    issues : list of str
        Deviations from the standard that were tolerated, one sentence each,
        that make OCCT misread the file (or may): when non-empty, OCCT should
        read :func:`normalise_iges` output rather than the file itself.
    cosmetic : list of str
        Deviations OCCT 7.9 is known to ignore harmlessly (blank lines,
        directory line counts, sequence numbers).
    """

    path: str
    start: str
    global_params: list
    param_delimiter: str
    record_delimiter: str
    units_flag: int | None
    model_scale: float
    resolution: float | None
    entities: list
    counts: dict
    issues: list
    cosmetic: list = dataclasses.field(default_factory=list)

    def __post_init__(self):
        self._by_de = {e.de: e for e in self.entities}

    def entity(self, de: int) -> IgesEntity | None:
        """The entity whose DE number is `de`, ``None`` if there is none."""
        return self._by_de.get(de)

    @property
    def unit_mm(self) -> float | None:
        """Length of the file's unit in mm, ``None`` if unknown."""
        return UNIT_MM.get(self.units_flag) if self.units_flag else None

    @property
    def needs_normalisation(self) -> bool:
        """True when OCCT should read :func:`normalise_iges` output."""
        return bool(self.issues)


# --------------------------------------------------------------------------
# low-level: records, numbers, parameter strings
# --------------------------------------------------------------------------

_TAIL = re.compile(r"([SGDPTBCsgdptbc])\s*(\d{1,7})\s*$")


def _read_records(path: str, issues: list, cosmetic: list) -> list:
    """Split the file into records, tolerating CRLF, tabs, short lines,
    lowercase section letters and blank lines."""
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise CadReadError(path, f"cannot read IGES file: {exc}") from exc
    if not raw.strip():
        raise CadReadError(path, "the IGES file is empty")
    # latin-1 never fails; IGES is ASCII, stray bytes survive into strings.
    text = raw.decode("latin-1").replace("\x1a", "")
    records, blank, lower, short, tabs = [], 0, 0, 0, 0
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            blank += 1
            continue
        if "\t" in line:
            tabs += 1
            line = line.expandtabs(8)
        if len(line) >= 80 and line[72] in "SGDPTBCsgdptbc" \
                and line[73:80].strip().isdigit():
            letter, seq, data = line[72], int(line[73:80]), line[:72]
        else:
            # Not in fixed columns: take the letter and sequence number from
            # the end of the line and pad the data to 72 columns.
            m = _TAIL.search(line)
            if m is None:
                raise CadReadError(
                    path, f"not an IGES file: line {n} has no section letter "
                          f"and sequence number in columns 73-80")
            short += 1
            letter, seq, data = m.group(1), int(m.group(2)), line[:m.start()]
            if letter.upper() == "P" and len(data) < 72:
                # The DE back-pointer is the last number before the letter;
                # the data before it may fill column 65 (research codes
                # write five 13-character fields): kept whole, the pointer
                # after it (see _param_record).
                mp = re.match(r"^(.*?)\s+(\d+)\s*$", data)
                if mp is not None:
                    body = f"{mp.group(1):<64}"
                    data = body + f"{int(mp.group(2)):>{max(72 - len(body), 2)}d}"
            if letter.upper() != "P" or len(data) <= 72:
                data = f"{data[:72]:<72}"
        if letter.islower():
            lower += 1
            letter = letter.upper()
        if letter in "BC":
            raise CadReadError(path, "binary or compressed IGES is not "
                                     "supported (section letter "
                                     f"'{letter}' on line {n})")
        records.append(_Line(letter, seq, data, n))
    if lower:
        issues.append(f"{lower} records have lowercase section letters "
                      f"(OCCT rejects the file)")
    if short:
        issues.append(f"{short} records are not in fixed 80-column form")
    if tabs:
        issues.append(f"{tabs} records contain tab characters")
    if blank:
        cosmetic.append(f"{blank} blank lines")
    return records


_POINTER = re.compile(r"(\d+)\s*$")


def _param_record(data: str, des) -> tuple[str, int | None]:
    """(parameter text, DE back-pointer or None) of one P record.

    The standard puts the data in columns 1-64 and the back-pointer in
    65-72. Research codes (pySpline among them) write five ``%12d,`` fields,
    65 characters, so column 65 holds the last delimiter: the back-pointer
    is the number right-justified before column 73, and what precedes it
    after column 64 is data. A number there that names no entity (``des``,
    the DE numbers) is no back-pointer, and columns 65-72 are ignored.
    """
    tail = data[64:]
    m = _POINTER.search(tail)
    if m is None or int(m.group(1)) not in des:
        return data[:64], None
    return data[:64] + tail[:m.start()].rstrip(), int(m.group(1))


def _to_int(tok: str) -> int:
    """IGES integer; a real with an integral value is accepted."""
    s = tok.strip()
    if not s:
        return 0
    try:
        return int(s)
    except ValueError:
        v = float(s.replace("D", "E").replace("d", "e"))
        if v != int(v):
            raise ValueError(f"{tok!r} is not an integer") from None
        return int(v)


def _to_float(tok: str) -> float:
    """IGES real (Fortran ``D`` exponent accepted, integers accepted)."""
    s = tok.strip().replace("D", "E").replace("d", "e")
    if not s:
        raise ValueError("empty value")
    v = float(s)
    if not math.isfinite(v):
        raise ValueError(f"{tok!r} is not finite")
    return v


def _fmt_real(x: float) -> str:
    """Shortest exact text of `x` with the decimal point IGES requires."""
    s = repr(float(x))
    if "e" in s:
        mant, exp = s.split("e")
        if "." not in mant:
            mant += "."
        return f"{mant}E{exp}"
    return s


_HOLL = re.compile(r"\s*(\d+)[Hh]")


def _split_params(text: str, pd: str, rd: str, issues: list | None = None,
                  where: str = ""):
    """Split parameter text into fields.

    Returns
    -------
    fields : list of str
        Hollerith strings as :class:`_Hollerith`, other fields stripped.
    starts : list of int
        Offset in `text` where each field starts.
    terminated : bool
        Whether the record delimiter was found.
    """
    fields, starts = [], []
    i, n = 0, len(text)
    while True:
        m = _HOLL.match(text, i)
        if m is not None:
            start = m.start(1)
            s0 = m.end()
            s1 = s0 + int(m.group(1))
            k = s1
            while k < n and text[k] == " ":
                k += 1
            if s1 <= n and (k >= n or text[k] in (pd, rd)):
                fields.append(_Hollerith(text[s0:s1]))
                i = k
            else:
                # Wrong count: the string ends at the next delimiter.
                ends = [j for j in (text.find(pd, s0), text.find(rd, s0))
                        if j >= 0]
                k = min(ends) if ends else n
                if issues is not None:
                    issues.append(f"{where}Hollerith string "
                                  f"{text[start:k].strip()!r} has a wrong "
                                  f"character count")
                fields.append(_Hollerith(text[s0:k].rstrip()))
                i = k
        else:
            ends = [j for j in (text.find(pd, i), text.find(rd, i)) if j >= 0]
            k = min(ends) if ends else n
            start = i
            fields.append(text[i:k].strip())
            i = k
        starts.append(start)
        if i >= n:
            return fields, starts, False
        if text[i] == rd:
            return fields, starts, True
        i += 1  # past the parameter delimiter


# --------------------------------------------------------------------------
# parse_iges
# --------------------------------------------------------------------------

def _usable_delimiter(c: str) -> bool:
    """A character that cannot be part of a number or a Hollerith count."""
    return len(c) == 1 and not c.isalnum() and c not in " +-."


def _parse_global(text: str, issues: list):
    """Delimiters of the global section and its parameters.

    The declared delimiters are believed only where the text agrees: the
    character that ends field 1 is the parameter delimiter, the last
    character of the section the record delimiter."""
    body = text.rstrip()
    if not body:
        issues.append("the global section is empty")
        return _DEFAULT_PD, _DEFAULT_RD, []
    pd, rd = _DEFAULT_PD, _DEFAULT_RD
    s = text.lstrip()
    if s.startswith("1H") and len(s) >= 4:
        pd = s[2]
        if s[3] != pd and _usable_delimiter(s[3]):
            # The declared delimiter is not the one that ends the field.
            issues.append(f"the global section declares parameter delimiter "
                          f"{pd!r} but uses {s[3]!r}")
            pd = s[3]
    elif not s.startswith(","):
        issues.append("the global section does not start with the parameter "
                      "delimiter field")
        fields, _, _ = _split_params(text, pd, rd, issues, "global section: ")
        if fields and isinstance(fields[0], _Hollerith) and len(fields[0]) > 1:
            # It starts with the product id: the two delimiter fields were
            # left out, so the other parameters are two places early.
            fields = ["", ""] + fields
        return pd, rd, fields
    # The record delimiter field follows the first parameter delimiter.
    j = text.find(pd, text.index(s[0]) + (3 if s.startswith("1H") else 0))
    rest = text[j + 1:].lstrip() if j >= 0 else ""
    if rest.startswith("1H") and len(rest) >= 3:
        rd = rest[2]
    last = body[-1]
    if last != rd and last != pd and _usable_delimiter(last):
        # The section must end with the record delimiter: believe the data.
        issues.append(f"the global section declares record delimiter "
                      f"{rd!r} but ends with {last!r}")
        rd = last
    if pd == rd or not (_usable_delimiter(pd) and _usable_delimiter(rd)):
        issues.append(f"the global section declares unusable delimiters "
                      f"{pd!r} and {rd!r}")
        pd, rd = _DEFAULT_PD, _DEFAULT_RD
    fields, _, terminated = _split_params(text, pd, rd, issues,
                                          "global section: ")
    if not terminated:
        issues.append("the global section is not ended by the record "
                      "delimiter")
    return pd, rd, fields


def _global_value(params, k, conv):
    """Global parameter `k` (1-based) converted, or None if absent/invalid."""
    if len(params) < k or params[k - 1] == "":
        return None
    try:
        return conv(params[k - 1])
    except (ValueError, TypeError):
        return None


def _recover_units(params, issues):
    """Units flag from global parameters 14 and 15 (None if unknown)."""
    flag = _global_value(params, 14, lambda t: None if isinstance(
        t, _Hollerith) else _to_int(t))
    name = params[14] if len(params) > 14 and isinstance(params[14],
                                                         _Hollerith) else None
    by_name = _NAME_UNIT.get(name.strip().upper()) if name else None
    if flag in UNIT_MM:
        if by_name is not None and by_name != flag:
            issues.append(f"units flag {flag} and units name {name!r} "
                          f"disagree; the flag is used")
        return flag
    if by_name is not None:
        if flag != 3:
            issues.append(f"units flag missing or invalid ({flag!r}); "
                          f"units {name!r} taken from the units name")
        return by_name
    issues.append("the units are not given (units flag/name missing or "
                  "unreadable)")
    return None


def _pick_delimiters(blocks, declared, issues):
    """Delimiters that the parameter section actually uses.

    Every entity's parameter data begins with its type number followed by the
    parameter delimiter, so the declared pair is checked against the data,
    and the defaults or the pair seen in the data are used when it does not
    fit (OCCT would read such a file as zero faces)."""
    sample = blocks[:50]
    if not sample:
        return declared

    def fits(pd, rd):
        for etype, text in sample:
            m = re.match(r"\s*0*(\d+)\s*(.)", text)
            if m is None or int(m.group(1)) != etype \
                    or m.group(2) not in (pd, rd) or rd not in text:
                return False
        return True

    cands = [declared, (_DEFAULT_PD, _DEFAULT_RD)]
    m = re.match(r"\s*\d+\s*(\S)", sample[0][1])
    if m is not None:
        tail = sample[0][1].rstrip()
        cands.append((m.group(1), tail[-1] if tail else _DEFAULT_RD))
    for pd, rd in cands:
        if pd != rd and fits(pd, rd):
            if (pd, rd) != declared:
                issues.append(f"the global section declares delimiters "
                              f"{declared[0]!r} {declared[1]!r} but the "
                              f"parameter section uses {pd!r} {rd!r}")
            return pd, rd
    return declared


def parse_iges(path) -> IgesFile:
    """Parse an IGES file tolerantly.

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    IgesFile

    Raises
    ------
    InputFileNotFound
        The file does not exist (a ``FileNotFoundError``).
    CadReadError
        The file is not IGES, or is truncated (no T section, section counts
        in T disagree with the file, parameter lines missing).
    IgesEntityError
        A directory entry or an entity's parameter data is malformed; the
        message names the entity type, DE number and file line.

    Notes
    -----
    Tolerated (and listed in :attr:`IgesFile.issues`): CRLF, tabs, lines not
    padded to 80 columns, lowercase section letters, blank lines, an empty or
    odd global section, Hollerith strings with wrong counts, delimiters that
    differ from the declared ones, directory line counts that disagree with
    the parameter lines found by back-pointer.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputFileNotFound(f"{path}: no such file")
    issues: list = []
    cosmetic: list = []
    records = _read_records(path, issues, cosmetic)
    sec = {k: [r for r in records if r.section == k] for k in _SECTIONS}
    if not sec["D"] and not sec["P"] and not sec["G"]:
        raise CadReadError(path, "not an IGES file (no G, D or P section)")
    order = "".join(r.section for r in records)
    if not re.fullmatch(r"S*G*D*P*T*", order):
        issues.append("sections are out of order")
    if not sec["T"]:
        raise CadReadError(path, "truncated IGES file: there is no T "
                                 "(terminate) section")
    tline = sec["T"][0]
    told = dict((k, int(v)) for k, v in
                re.findall(r"([SGDP])\s*(\d+)", tline.data[:32].upper()))
    counts = {k: len(sec[k]) for k in "SGDP"}
    bad = [f"{k}={told.get(k)} (file has {counts[k]})" for k in "SGDP"
           if told.get(k) != counts[k]]
    if bad:
        raise CadReadError(path, "truncated or corrupted IGES file: the T "
                                 "section counts disagree with the records "
                                 "found: " + ", ".join(bad))
    if len(sec["D"]) % 2:
        raise CadReadError(path, "truncated IGES file: odd number of "
                                 "directory lines")

    start = "".join(r.data for r in sec["S"]).rstrip()
    gtext = "".join(r.data for r in sec["G"])
    pd, rd, gparams = _parse_global(gtext, issues)

    # --- directory entries -------------------------------------------------
    entities = []
    dlines = sec["D"]
    for k in range(0, len(dlines), 2):
        l1, l2 = dlines[k], dlines[k + 1]
        de = k + 1
        if l1.seq != de:
            cosmetic.append(f"directory line {l1.file_line} has sequence "
                          f"number {l1.seq}, expected {de}")
        raw = [l1.data[8 * i:8 * i + 8] for i in range(9)] + \
              [l2.data[8 * i:8 * i + 8] for i in range(9)]
        try:
            etype = _to_int(raw[0])
        except ValueError:
            raise IgesEntityError(
                path, f"directory entry DE {de} (file line {l1.file_line}): "
                      f"entity type {raw[0].strip()!r} is not a number",
                directory_line=de, line=l1.file_line) from None
        vals = []
        for i, f in enumerate(raw):
            if i in (8, 14, 15, 16):   # status, reserved, label: text
                vals.append(f)
                continue
            try:
                vals.append(_to_int(f))
            except ValueError:
                if i == 17:            # subscript: keep what is there
                    vals.append(f)
                    continue
                line = l1 if i < 9 else l2
                raise IgesEntityError(
                    path, f"entity {etype} (DE {de}, file line "
                          f"{line.file_line}): directory field "
                          f"{i + 1 + (i >= 9)}"
                          f" {f.strip()!r} is not an integer",
                    entity_type=etype, directory_line=de,
                    line=line.file_line) from None
        status = raw[8].strip().replace(" ", "0").zfill(8)
        if not status.isdigit() or len(status) != 8:
            raise IgesEntityError(
                path, f"entity {etype} (DE {de}, file line {l1.file_line}): "
                      f"status number {raw[8]!r} is not 8 digits",
                entity_type=etype, directory_line=de, line=l1.file_line)
        if vals[9] != etype:
            issues.append(f"entity {etype} (DE {de}): second directory line "
                          f"says type {vals[9]}")
        entities.append(IgesEntity(
            de=de, entity_type=etype, form=vals[13], param_pointer=vals[1],
            param_line_count=vals[12], transform=vals[6], status=status,
            label=raw[16].strip(), fields=tuple(vals), file_line=l1.file_line))

    # --- parameter data, joined by DE back-pointer -------------------------
    plines = sec["P"]
    des = {e.de for e in entities}
    records = [_param_record(r.data, des) for r in plines]
    groups: dict = {}
    for pos, (r, (_, bp)) in enumerate(zip(plines, records), start=1):
        if r.seq != pos:
            cosmetic.append(f"parameter line {r.file_line} has sequence "
                            f"number {r.seq}, expected {pos}")
        groups.setdefault(bp, []).append(pos - 1)
    if None in groups:
        issues.append(f"{len(groups[None])} parameter lines have no DE "
                      f"back-pointer before column 73")
    blocks, spans = [], []
    for e in entities:
        lines = groups.get(e.de, [])
        lo = e.param_pointer - 1
        if len(lines) < max(e.param_line_count, 1) and 0 <= lo < len(plines):
            # The back-pointers give fewer lines than the directory (none
            # at all, or some unreadable): the directory's pointer and
            # count, up to a line that points to another entity.
            span = []
            for k in range(lo, min(lo + max(e.param_line_count, 1), len(plines))):
                if records[k][1] not in (None, e.de):
                    break
                span.append(k)
            if len(span) > len(lines):
                lines = span
        if not lines:
            if e.param_pointer > len(plines):
                raise CadReadError(
                    path, f"truncated IGES file: {e.describe()} points to "
                          f"parameter line {e.param_pointer} but the file has "
                          f"{len(plines)}")
            raise IgesEntityError(
                path, f"{e.describe()}: no parameter lines point back to it",
                entity_type=e.entity_type, directory_line=e.de,
                line=e.file_line)
        if len(lines) < e.param_line_count and lo + e.param_line_count > len(plines):
            # Lines really missing: the file ends before the directory's
            # count (a count merely too large mid-file is cosmetic; a cut
            # inside the data shows as data not ended by the delimiter).
            raise CadReadError(
                path, f"truncated IGES file: {e.describe()} has "
                      f"{len(lines)} parameter lines, its directory entry "
                      f"says {e.param_line_count} (the file ends after "
                      f"parameter line {len(plines)})")
        first = plines[lines[0]]
        if len(lines) != e.param_line_count or first.seq != e.param_pointer:
            cosmetic.append(f"{e.describe()}: directory says parameter lines "
                          f"{e.param_pointer}+{e.param_line_count}, found "
                          f"{first.seq}+{len(lines)}")
        texts = [records[k][0] for k in lines]
        spans.append(([plines[k] for k in lines], np.cumsum([0] + [len(t) for t in texts[:-1]])))
        blocks.append((e.entity_type, "".join(texts)))

    pd, rd = _pick_delimiters(blocks, (pd, rd), issues)
    for e, (_, text), (lines, offsets) in zip(entities, blocks, spans):
        fields, starts, terminated = _split_params(
            text, pd, rd, issues, f"{e.describe()}: ")
        if not terminated:
            raise IgesEntityError(
                path, f"{e.describe()}: parameter data (file lines "
                      f"{lines[0].file_line}-{lines[-1].file_line}) is not "
                      f"ended by the record delimiter {rd!r}",
                entity_type=e.entity_type, directory_line=e.de,
                line=lines[-1].file_line)
        try:
            first = _to_int(fields[0])
        except ValueError:
            first = None
        if first != e.entity_type:
            raise IgesEntityError(
                path, f"{e.describe()}: parameter data on file line "
                      f"{lines[0].file_line} starts with {fields[0]!r}, not "
                      f"with the entity type",
                entity_type=e.entity_type, directory_line=e.de,
                line=lines[0].file_line)
        e.params = fields
        at = np.searchsorted(offsets, starts, side="right") - 1
        e.param_file_lines = [lines[k].file_line for k in at]
        e.param_seqs = [lines[k].seq for k in at]

    units_flag = _recover_units(gparams, issues)
    scale = _global_value(gparams, 13, _to_float)
    if scale is None or scale <= 0:
        if gparams:
            issues.append("model space scale missing or invalid")
        scale = 1.0
    resolution = _global_value(gparams, 19, _to_float)
    for msg in issues + cosmetic:
        log.info("%s: %s", path, msg)
    return IgesFile(path=path, start=start, global_params=gparams,
                    param_delimiter=pd, record_delimiter=rd,
                    units_flag=units_flag, model_scale=scale,
                    resolution=resolution, entities=entities, counts=counts,
                    issues=issues, cosmetic=cosmetic)


# --------------------------------------------------------------------------
# entity 128
# --------------------------------------------------------------------------

class _Params:
    """Sequential reader of an entity's parameters with precise errors."""

    def __init__(self, iges: IgesFile, ent: IgesEntity):
        self.iges, self.ent, self.i = iges, ent, 1
        self.integer_reals = 0

    def error(self, msg, index=None):
        e = self.ent
        i = self.i if index is None else index
        if i < len(e.params):
            where = (f"parameter {i} on file line {e.param_file_lines[i]} "
                     f"(P {e.param_seqs[i]})")
            line = e.param_file_lines[i]
        else:
            where = (f"parameter data ending on file line "
                     f"{e.param_file_lines[-1]} (P {e.param_seqs[-1]})")
            line = e.param_file_lines[-1]
        return IgesEntityError(
            self.iges.path, f"entity {e.entity_type} (DE {e.de}, file line "
                            f"{e.file_line}), {where}: {msg}",
            entity_type=e.entity_type, directory_line=e.de, line=line)

    def _take(self, what):
        if self.i >= len(self.ent.params):
            raise self.error(f"parameter data ends before {what}")
        tok = self.ent.params[self.i]
        if isinstance(tok, _Hollerith):
            raise self.error(f"{what} is a string {tok!r}")
        self.i += 1
        return tok

    def int(self, what, default=None):
        tok = self._take(what)
        if tok == "" and default is not None:
            return default
        try:
            return _to_int(tok)
        except ValueError:
            raise self.error(f"{what} {tok!r} is not an integer",
                             self.i - 1) from None

    def reals(self, n, what):
        out = np.empty(n)
        for k in range(n):
            tok = self._take(f"{what} (value {k + 1} of {n})")
            try:
                out[k] = _to_float(tok)
            except ValueError as exc:
                raise self.error(f"{what} value {k + 1} of {n}: {exc}",
                                 self.i - 1) from None
            if not any(c in tok for c in ".EeDd"):
                self.integer_reals += 1
        return out


def _transform_of(iges: IgesFile, de: int, seen=()):
    """3x4 matrix [R|t] of the 124 entity at `de`, composed with the 124s it
    points to in its own directory entry (which apply after it)."""
    ent = iges.entity(de)
    if ent is None or ent.entity_type != 124 or de in seen:
        raise IgesEntityError(
            iges.path, f"transformation matrix pointer DE {de} does not name "
                       f"a 124 entity", entity_type=124, directory_line=de,
            line=ent.file_line if ent else None)
    rd = _Params(iges, ent)
    v = rd.reals(12, "transformation matrix").reshape(3, 4)
    if ent.transform:
        outer = _transform_of(iges, ent.transform, seen + (de,))
        v = np.hstack([outer[:, :3] @ v[:, :3],
                       (outer[:, :3] @ v[:, 3] + outer[:, 3])[:, None]])
    return v


def _entity_transform(iges: IgesFile, ent: IgesEntity):
    """Matrix of an entity's own directory field 7, ``None`` if identity."""
    return _transform_of(iges, ent.transform) if ent.transform else None


def _referrers(iges: IgesFile) -> dict:
    """DE number -> list of (consumer DE, consumer type) that use it as a
    surface (or as a subfigure member)."""
    refs: dict = {}
    for e in iges.entities:
        idx = []
        if e.entity_type in _SURFACE_POINTER:
            idx = [_SURFACE_POINTER[e.entity_type]]
        elif e.entity_type == 308 and len(e.params) > 3:
            try:
                n = _to_int(e.params[3])
            except ValueError:
                n = 0
            idx = range(4, 4 + n)
        for i in idx:
            if i < len(e.params) and not isinstance(e.params[i], _Hollerith):
                try:
                    target = _to_int(e.params[i])
                except ValueError:
                    continue
                refs.setdefault(abs(target), []).append((e.de, e.entity_type))
    return refs


def _parse_128(iges: IgesFile, ent: IgesEntity, refs: dict) -> dict:
    rd = _Params(iges, ent)
    k1 = rd.int("K1 (upper index of the first sum)")
    k2 = rd.int("K2 (upper index of the second sum)")
    m1 = rd.int("M1 (degree in u)")
    m2 = rd.int("M2 (degree in v)")
    props = [rd.int(f"PROP{i}", default=0) for i in range(1, 6)]
    for i, val in enumerate(props, start=1):
        if val not in (0, 1):
            raise rd.error(f"PROP{i} is {val}, must be 0 or 1", 4 + i)
    if m1 < 1 or m2 < 1:
        raise rd.error(f"degrees M1={m1}, M2={m2} must be at least 1", 3)
    if k1 < m1 or k2 < m2:
        raise rd.error(f"K1={k1}, K2={k2} give fewer poles than degree+1 "
                       f"(M1={m1}, M2={m2})", 1)
    nu, nv = k1 + 1, k2 + 1
    # IGES 5.3, entity 128: A = N1 + 2 M1 with N1 = 1 + K1 - M1, so the
    # first knot sequence S(-M1)..S(N1+M1) has A + 1 = K1 + M1 + 2 values.
    c = nu * nv
    need = 10 + (k1 + m1 + 2) + (k2 + m2 + 2) + 4 * c + 4
    have = len(ent.params)
    span = (f"parameter data on file lines {ent.param_file_lines[0]}-"
            f"{ent.param_file_lines[-1]}")
    counts = (f"K1={k1}, K2={k2}, M1={m1}, M2={m2} require {need - 1} "
              f"parameters after the type ({k1 + m1 + 2} + {k2 + m2 + 2} "
              f"knots, {c} weights, {3 * c} coordinates, 4 parameter limits)")
    if have < need - 4 or need - 4 < have < need:
        raise rd.error(f"{counts} but there are {have - 1} ({span})",
                       have - 1)
    if have > need:
        # Only the standard's trailing pointer groups may follow: NA, NA
        # pointers, then optionally NB, NB pointers.  Anything else means the
        # counts do not describe the data (a silent mis-read otherwise).
        extra = ent.params[need:]
        try:
            na = _to_int(extra[0])
            rest = extra[1 + na:]
            ok = na >= 0 and len(extra) >= 1 + na and (
                not rest or (_to_int(rest[0]) >= 0
                             and len(rest) == 1 + _to_int(rest[0])))
            ok = ok and all(not isinstance(t, _Hollerith) and _to_int(t) >= 0
                            for t in extra)
        except ValueError:
            ok = False
        if not ok:
            raise rd.error(f"{counts} but there are {have - 1}: "
                           f"{have - need} values too many ({span})", need)
    ku = rd.reals(k1 + m1 + 2, "first knot sequence")
    kv = rd.reals(k2 + m2 + 2, "second knot sequence")
    for name, kn, first in (("first", ku, 10), ("second", kv,
                                                10 + k1 + m1 + 2)):
        bad = np.nonzero(np.diff(kn) < 0)[0]
        if bad.size:
            raise rd.error(f"the {name} knot sequence decreases at value "
                           f"{bad[0] + 2}", first + bad[0] + 1)
    iw = rd.i
    w = rd.reals(c, "weights").reshape(nv, nu).T      # u index fastest
    if np.any(w <= 0):
        j = int(np.argmax(w.T.ravel() <= 0))
        raise rd.error("weights must be positive", iw + j)
    xyz = rd.reals(3 * c, "control points").reshape(nv, nu, 3)
    poles = xyz.transpose(1, 0, 2).copy()
    if have >= need:
        u0, u1, v0, v1 = rd.reals(4, "parameter limits U(0) U(1) V(0) V(1)")
    else:
        # Some writers stop after the poles: the natural domain is meant.
        u0, u1, v0, v1 = ku[m1], ku[k1 + 1], kv[m2], kv[k2 + 1]
        log.warning("%s: %s has no parameter limits; using the knot range",
                    iges.path, ent.describe())
    if not (u0 < u1 and v0 < v1):
        raise rd.error(f"empty parameter range U [{u0}, {u1}], "
                       f"V [{v0}, {v1}]", rd.i - 4)
    tol_u = 1e-9 * max(1.0, abs(ku[0]), abs(ku[-1]))
    tol_v = 1e-9 * max(1.0, abs(kv[0]), abs(kv[-1]))
    if u0 < ku[m1] - tol_u or u1 > ku[k1 + 1] + tol_u \
            or v0 < kv[m2] - tol_v or v1 > kv[k2 + 1] + tol_v:
        raise rd.error(f"parameter range U [{u0}, {u1}] V [{v0}, {v1}] "
                       f"leaves the knot range U [{ku[m1]}, {ku[k1 + 1]}] "
                       f"V [{kv[m2]}, {kv[k2 + 1]}]", rd.i - 4)
    rational = props[2] == 0 and not np.all(w == w.flat[0])
    return {
        "path": iges.path,
        "de": ent.de,
        "line": ent.file_line,
        "param_line": ent.first_param_line,
        "form": ent.form,
        "status": ent.status,
        "label": ent.label,
        "degrees": (m1, m2),
        "knots_u": ku,
        "knots_v": kv,
        "weights": w if props[2] == 0 else np.ones_like(w),
        "poles": poles,
        "range": (float(u0), float(u1), float(v0), float(v1)),
        "closed": (bool(props[0]), bool(props[1])),
        "periodic": (bool(props[3]), bool(props[4])),
        "rational": bool(rational),
        "polynomial_flag": bool(props[2]),
        "transform": _entity_transform(iges, ent),
        "independent": ent.subordinate == 0,
        "used_by": [de for de, _ in refs.get(ent.de, [])],
        "integer_reals": rd.integer_reals,
    }


def bspline_surfaces(iges: IgesFile) -> list:
    """Exact definitions of all rational B-spline surfaces (entity 128).

    Parameters
    ----------
    iges : IgesFile

    Returns
    -------
    list of dict
        One per 128 entity, in directory order, with keys

        ``de``, ``line``, ``param_line``
            DE number, file line of the directory entry and of the first
            parameter line.
        ``degrees``
            ``(p, q)`` = (M1, M2).
        ``knots_u``, ``knots_v``
            Full knot vectors, K1+M1+2 and K2+M2+2 values.
        ``weights``
            ``(n_u, n_v)`` array, n_u = K1+1 (all ones when PROP3 says
            polynomial, which is how OCCT reads it too).
        ``poles``
            ``(n_u, n_v, 3)`` array.  The file lists them with the u index
            varying fastest: P(0,0), P(1,0), ..., P(K1,0), P(0,1), ...
        ``range``
            ``(U0, U1, V0, V1)``.
        ``closed``, ``periodic``
            PROP1/PROP2 and PROP4/PROP5 as booleans (periodic surfaces are
            still given by their full, unclamped knot vectors, which define
            them exactly without any periodic conversion).
        ``rational``
            Weights matter (PROP3 = 0 and the weights are not all equal).
        ``transform``
            ``(3, 4)`` matrix ``[R | t]`` of the entity's 124 chain, or
            ``None``.  Poles are *not* transformed.
        ``independent``, ``used_by``
            Subordinate switch 00, and the DE numbers of the entities that
            use the surface (143/144/141/142/140/510/308).
        ``status``, ``form``, ``label``, ``polynomial_flag``,
        ``integer_reals``
            As in the file; ``integer_reals`` counts real fields written
            without a decimal point or exponent.

    Raises
    ------
    IgesEntityError
        A 128 entity is malformed: counts that disagree with K1, K2, M1, M2,
        a value that is not a number, decreasing knots, non-positive
        weights, or an empty/out-of-knots parameter range.  The message
        names entity type 128, the DE number and the file line of the
        offending value.
    """
    refs = _referrers(iges)
    out = [_parse_128(iges, e, refs) for e in iges.entities
           if e.entity_type == 128]
    n_int = sum(s["integer_reals"] for s in out)
    if n_int:
        log.info("%s: %d real values of 128 entities are written as "
                 "integers", iges.path, n_int)
    return out


# --------------------------------------------------------------------------
# which entities must become faces
# --------------------------------------------------------------------------

def face_entities(iges: IgesFile) -> list:
    """Entities that a faithful translation turns into one face each.

    The rule (it matches what OCCT 7.9 transfers with its default settings):

    * every trimmed surface (144), bounded surface (143) and face (510);
    * every surface entity (128, 114, 118, 120, 122, 140, 190-198, and 108
      in its bounded forms) that no other entity uses as its surface
      (143, 144, 141, 142, 140, 510) or as a subfigure member (308) --
      whatever its status: research codes write raw 128 surfaces marked
      dependent or blanked, and OCCT still transfers them as roots.

    Blanked entities are counted (``read.iges.onlyvisible`` = 0, the
    default); 308 subfigure definitions and their 408 instances are not
    expanded.

    Parameters
    ----------
    iges : IgesFile

    Returns
    -------
    list of IgesEntity
        In directory order.
    """
    refs = _referrers(iges)
    out = []
    for e in iges.entities:
        if e.entity_type in _FACE_TYPES:
            if not any(t == 308 for _, t in refs.get(e.de, [])):
                out.append(e)
        elif e.entity_type in _SURFACE_TYPES and e.de not in refs:
            if e.entity_type == 108 and e.form == 0:
                continue  # unbounded plane: no face
            out.append(e)
    return out


def expected_face_count(iges: IgesFile) -> int:
    """Number of faces the file must give: ``len(face_entities(iges))``.

    A translation giving fewer faces has lost surfaces.  Compare with ``<``:
    OCCT may legitimately give more (e.g. a 143/144 whose trimming splits
    it, or a subfigure instanced twice).
    """
    return len(face_entities(iges))


# --------------------------------------------------------------------------
# normalise_iges
# --------------------------------------------------------------------------

def _holl(s: str) -> str:
    return f"{len(s)}H{s}"


def _wrap(tokens, width, pd=_DEFAULT_PD, rd=_DEFAULT_RD):
    """Lay out tokens on lines of `width` columns; only Hollerith strings
    (which the standard lets span lines) are ever cut."""
    lines, cur = [], ""
    last = len(tokens) - 1
    for k, (text, splittable) in enumerate(tokens):
        t = text + (rd if k == last else pd)
        if len(cur) + len(t) > width:
            if splittable:
                room = width - len(cur)
                lines.append(cur + t[:room])
                t = t[room:]
                while len(t) > width:
                    lines.append(t[:width])
                    t = t[width:]
                cur = t
                continue
            if cur:
                lines.append(cur)
            cur = ""
        cur += t
    if cur:
        lines.append(cur)
    return lines


def _raw_tokens(params):
    """Re-emit parameters as written (Hollerith counts made right)."""
    out = []
    for p in params:
        if isinstance(p, _Hollerith):
            out.append((_holl(p), True))
        else:
            out.append((p, False))
    return out


def _tokens_128(s: dict, ent: IgesEntity):
    """Parameters of a 128 entity with every real written as a real."""
    p, q = s["degrees"]
    nu, nv = s["weights"].shape
    props = [int(s["closed"][0]), int(s["closed"][1]),
             int(s["polynomial_flag"]), int(s["periodic"][0]),
             int(s["periodic"][1])]
    ints = [128, nu - 1, nv - 1, p, q] + props
    reals = list(s["knots_u"]) + list(s["knots_v"])
    reals += list(s["weights"].T.ravel())
    reals += list(s["poles"].transpose(1, 0, 2).ravel())
    reals += list(s["range"])
    toks = [(str(i), False) for i in ints] + \
           [(_fmt_real(x), False) for x in reals]
    # Keep trailing associativity/property pointers, if any.
    n_std = 10 + len(s["knots_u"]) + len(s["knots_v"]) + 4 * nu * nv + 4
    toks += _raw_tokens(ent.params[n_std:])
    return toks


def _tokens_126(ent: IgesEntity):
    """Parameters of a 126 curve with reals as reals, or ``None`` when the
    counts do not fit (then the entity is re-emitted as written)."""
    try:
        k, m = _to_int(ent.params[1]), _to_int(ent.params[2])
        n_real = (k + m + 2) + (k + 1) + 3 * (k + 1) + 2 + 3
        head = [str(_to_int(t)) for t in ent.params[:7]]
        body = ent.params[7:7 + n_real]
        if len(body) < n_real - 3 or any(isinstance(t, _Hollerith)
                                         for t in body):
            return None
        reals = [_fmt_real(_to_float(t)) for t in body]
    except (ValueError, IndexError):
        return None
    rest = ent.params[7 + n_real:] if len(body) == n_real else []
    return [(t, False) for t in head + reals] + _raw_tokens(rest)


def _global_tokens(iges: IgesFile, max_coord: float):
    """A standard 26-parameter global section, keeping what is valid."""
    g = iges.global_params

    def text(k, default):
        v = g[k - 1] if len(g) >= k else None
        v = v if isinstance(v, _Hollerith) and v.strip() else default
        return _holl(v) if v else ""    # an empty field, not "0H"

    def number(k, conv, ok, default):
        v = _global_value(g, k, conv)
        if isinstance(g[k - 1] if len(g) >= k else None, _Hollerith) \
                or v is None or not ok(v):
            return default
        return v

    base = os.path.basename(iges.path)
    flag = iges.units_flag
    if flag is None:
        # Units unknown: say MM, OCCT's own unit, so that the coordinates are
        # read as written instead of being scaled by 25.4 (the IGES default,
        # inch, which OCCT applies to a file that does not say).
        flag = 2
        log.warning("%s: no units in the global section; the coordinates "
                    "are taken as written (MM)", iges.path)
    date = text(18, "19700101.000000")
    res = number(19, _to_float, lambda v: v > 0, 1.0e-6)
    toks = [
        _holl(","), _holl(";"),
        text(3, "unknown"), text(4, base), text(5, "unknown"),
        text(6, "unknown"),
        str(number(7, _to_int, lambda v: v > 0, 32)),
        str(number(8, _to_int, lambda v: v > 0, 38)),
        str(number(9, _to_int, lambda v: v > 0, 6)),
        str(number(10, _to_int, lambda v: v > 0, 308)),
        str(number(11, _to_int, lambda v: v > 0, 15)),
        text(12, "unknown"),
        _fmt_real(iges.model_scale),
        str(flag), _holl(_UNIT_NAME[flag]),
        str(number(16, _to_int, lambda v: v > 0, 1)),
        _fmt_real(number(17, _to_float, lambda v: v >= 0, 0.0)),
        date,
        _fmt_real(res),
        _fmt_real(number(20, _to_float, lambda v: v > 0,
                         max(max_coord, 1.0))),
        text(21, ""), text(22, ""),
        str(number(23, _to_int, lambda v: 1 <= v <= 11, 11)),
        str(number(24, _to_int, lambda v: 0 <= v <= 7, 0)),
        text(25, date[date.index("H") + 1:]),
    ]
    return [(t, bool(re.match(r"\d+H", t))) for t in toks]


def normalise_iges(path_or_iges) -> str:
    """The file rewritten in a form OCCT reads faithfully.

    * reals with a decimal point wherever entities 128 and 126 have reals
      (values are kept exactly: the shortest round-trip repr is written);
    * a standard global section with ``,`` and ``;`` as delimiters, all 26
      parameters, keeping the product ids, dates, model scale, resolution and
      units where they can be recovered; when the units cannot be recovered
      ``MM`` is written, so that OCCT (whose unit is mm) keeps the numbers
      as written instead of scaling them by 25.4;
    * fixed 80-column records, uppercase section letters, parameter data
      re-laid with DE back-pointers in columns 65-72, directory pointers and
      line counts recomputed, a T section with the true counts.

    Entities keep their order, so DE numbers (and every pointer) are
    unchanged.  Comments after record delimiters are dropped.

    Parameters
    ----------
    path_or_iges : str, os.PathLike or IgesFile

    Returns
    -------
    str
        The new file's text (``\\n`` line ends).

    Raises
    ------
    CadReadError, IgesEntityError
        As :func:`parse_iges` and :func:`bspline_surfaces`.
    """
    iges = path_or_iges if isinstance(path_or_iges, IgesFile) \
        else parse_iges(path_or_iges)
    surfs = {s["de"]: s for s in bspline_surfaces(iges)}
    max_coord = max((float(np.abs(s["poles"]).max()) for s in surfs.values()),
                    default=1.0)
    out = []
    start = iges.start or "IGES file rewritten by cadadapt"
    start = "".join(c if 32 <= ord(c) < 127 else " " for c in start)
    s_lines = [start[i:i + 72] for i in range(0, len(start), 72)]
    for i, s in enumerate(s_lines, start=1):
        out.append(f"{s:<72}S{i:7d}")
    g_lines = _wrap(_global_tokens(iges, max_coord), 72)
    for i, s in enumerate(g_lines, start=1):
        out.append(f"{s:<72}G{i:7d}")
    p_blocks = []
    for e in iges.entities:
        if e.entity_type == 128:
            toks = _tokens_128(surfs[e.de], e)
        elif e.entity_type == 126:
            toks = _tokens_126(e) or _raw_tokens(e.params)
        else:
            toks = _raw_tokens(e.params)
        p_blocks.append(_wrap(toks, 64))
    d_out, p_out, ptr = [], [], 1
    for e, lines in zip(iges.entities, p_blocks):
        f = list(e.fields)
        f[1], f[12] = ptr, len(lines)

        def col(v):
            return f"{v:8d}" if isinstance(v, int) else f"{v.strip():>8}"
        d1 = "".join(col(v) for v in f[:8]) + f"{e.status:>8}"
        d2 = "".join(col(v) for v in f[9:14]) + f"{'':8}{'':8}" \
            + f"{e.label[:8]:>8}" + col(f[17])
        d_out.append(f"{d1}D{e.de:7d}")
        d_out.append(f"{d2}D{e.de + 1:7d}")
        for s in lines:
            p_out.append(f"{s:<64}{e.de:8d}P{ptr:7d}")
            ptr += 1
    out += d_out + p_out
    out.append(f"S{len(s_lines):7d}G{len(g_lines):7d}D{len(d_out):7d}"
               f"P{len(p_out):7d}{'':40}T{1:7d}")
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------
# Helpers of the tolerant read (pure Python; the OCCT side is in iges_read)
# --------------------------------------------------------------------------

def natural_128(iges: IgesFile, ent: IgesEntity):
    """DE of the 128 a face entity is exactly (untrimmed), else None:
    a 128 itself, or a 144 whose outer boundary is the surface's own
    (N1 = 0) with no holes (N2 = 0)."""
    if ent.entity_type == 128:
        return ent.de
    if ent.entity_type == 144 and len(ent.params) >= 4:
        try:
            pts, n1, n2 = (_to_int(t) for t in ent.params[1:4])
        except ValueError:
            return None
        target = iges.entity(pts)
        if n1 == 0 and n2 == 0 and target is not None \
                and target.entity_type == 128:
            return pts
    return None


def raise_load_fail(iges: IgesFile, fails):
    """The normalised text still fails OCCT's load check: name the entity
    (DE numbers are those of the original file)."""
    num, msg = next(((k, m) for k, m in fails if k > 0), fails[0])
    ent = iges.entity(2 * num - 1) if num > 0 else None
    more = f" (and {len(fails) - 1} more)" if len(fails) > 1 else ""
    if ent is None:
        raise CadReadError(iges.path, f"OCCT's IGES reader rejects the file "
                                      f"even normalised: {msg}{more}")
    raise IgesEntityError(
        iges.path, f"{ent.describe()}: OCCT's IGES reader rejects it: "
                   f"{msg}{more}", entity_type=ent.entity_type,
        directory_line=ent.de, line=ent.file_line)
