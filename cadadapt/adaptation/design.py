"""The design vector of a deformation spec: its continuous parameters in
spec order, for optimisers and for the derivatives of the adapted grid
(:meth:`cadadapt.Adapter.jvp`, :meth:`cadadapt.Adapter.vjp`).

Per ``[[deform]]`` table, in the order of the spec:

========== ======================================= =================
kind       parameters                               size
========== ======================================= =================
bump       ``amplitude``                            1
translate  ``vector`` (x, y, z)                     3
rotate     ``angle_deg``                            1
poles      ``displacements`` (nu, nv, 3), C order   nu * nv * 3
ffd        ``displacements`` (l, m, n, 3), C order  l * m * n * 3
========== ======================================= =================

Directions, axes, centres, boxes and lattice shapes are not design
variables: they fix what the parameters mean.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import DeformationSpecError

__all__ = ["design_vector", "design_names", "with_design", "design_sizes"]

_XYZ = "xyz"


def _slots(d) -> list[tuple[str, tuple]]:
    """(parameter name, shape) of the design variables of one deformation."""
    if d.kind == "bump":
        return [("amplitude", ())]
    if d.kind == "translate":
        return [("vector", (3,))]
    if d.kind == "rotate":
        return [("angle_deg", ())]
    return [("displacements", np.shape(d.params["displacements"]))]


def design_sizes(deformations) -> list[int]:
    """(len(deformations),) how many design variables each deformation has."""
    return [sum(int(np.prod(shape)) for _, shape in _slots(d)) for d in deformations]


def design_vector(deformations) -> np.ndarray:
    """The spec's design variables, in spec order.

    Parameters
    ----------
    deformations : list of Deformation
        What :func:`cadadapt.read_deformations` returns.

    Returns
    -------
    (n,) float
        Bump amplitudes, translation vectors, rotation angles (degrees),
        pole and FFD lattice displacements (C order), table by table.
    """
    parts = [np.ravel(np.asarray(d.params[name], dtype=float)) for d in deformations for name, _ in _slots(d)]
    return np.concatenate(parts) if parts else np.zeros(0)


def design_names(deformations) -> list[str]:
    """(n,) labels of :func:`design_vector`'s entries, e.g.
    ``"deform[1].bump.amplitude"``, ``"deform[2].translate.vector.x"``,
    ``"deform[3].poles.displacements[0,4].z"`` (tables numbered from 1, as
    in the messages)."""
    names = []
    for k, d in enumerate(deformations, start=1):
        for name, shape in _slots(d):
            head = f"deform[{k}].{d.kind}.{name}"
            if shape == ():
                names.append(head)
            elif len(shape) == 1:
                names += [f"{head}.{_XYZ[c]}" for c in range(3)]
            else:
                for idx in np.ndindex(*shape[:-1]):
                    names += [f"{head}[{','.join(map(str, idx))}].{_XYZ[c]}" for c in range(3)]
    return names


def with_design(deformations, x) -> list:
    """The deformations with the design variables ``x`` in place (the
    inverse of :func:`design_vector`: ``with_design(defs,
    design_vector(defs))`` is the spec itself).

    Parameters
    ----------
    deformations : list of Deformation
    x : (n,) float
        Finite values, n = ``len(design_vector(deformations))``.

    Returns
    -------
    list of Deformation
        New deformations (the input is not modified).

    Raises
    ------
    DeformationSpecError
        When ``x`` has the wrong length or a non-finite value.
    """
    x = np.asarray(x, dtype=float)
    n = sum(design_sizes(deformations))
    if x.shape != (n,):
        raise DeformationSpecError(f"design vector: the spec has {n} design variables, got an array of shape "
                                   f"{x.shape}")
    if not np.all(np.isfinite(x)):
        raise DeformationSpecError(f"design vector: entry {int(np.flatnonzero(~np.isfinite(x))[0])} is not finite")
    out, k = [], 0
    for d in deformations:
        params = dict(d.params)
        for name, shape in _slots(d):
            m = int(np.prod(shape))
            params[name] = float(x[k]) if shape == () else x[k:k + m].reshape(shape).copy()
            k += m
        out.append(dataclasses.replace(d, params=params))
    return out
