"""Second pass for failed disks, started from their converged neighbours (third law).

A disk whose fit ended in a wrong local minimum usually has converged neighbours; for a
contact (i, j) Newton's third law gives the force on i as minus the force the converged
neighbour j measured on its own side (with the conventions of
:func:`granlab.plugins.force_solver.reconcile.side_vectors`: ``f_ij = f_ji``,
``alpha_ij = alpha_ji``). The disk's remaining contacts (walls, unconverged neighbours)
start from the disk's own G^2 split, rescaled by the known sides, then corrected (least
change) so that the disk is in force and torque balance. The failed disks are re-solved
in one batch from these guesses (``DiskBatch.warm``: LM starts from them directly), and a
new fit is kept only where its residual is lower. At most ``rounds`` rounds: a disk
recovered in round 1 seeds its failed neighbours in round 2.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .contacts import ContactList
from .reconcile import partner_index, side_vectors
from .solver import SolverSettings, pack_batch, solve_batch


def partner_sides(cl: ContactList) -> np.ndarray:
    """(m,) index of the other side of each disk-disk contact side (-1: wall or none)."""
    return partner_index(cl.disk, cl.other)


def third_law_vectors(cl: ContactList, f_side_n: np.ndarray, alpha_side: np.ndarray,
                      ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forces on each side known from a converged neighbour.

    Parameters
    ----------
    cl : the frame's contact sides.
    f_side_n, alpha_side : (m,) one-sided fits, N and rad.
    ok : (n,) bool, disks whose fit is trusted (converged).

    Returns
    -------
    known : (m,) bool, sides whose partner side belongs to an ``ok`` disk.
    vec : (m, 2) force on the side's disk (N, cell frame): minus the partner's force.
    """
    partner = partner_sides(cl)
    known = partner >= 0
    known[known] = ok[cl.disk[partner[known]]]
    vec = np.zeros((cl.disk.size, 2))
    if known.any():
        t = partner[known]
        vec[known] = -side_vectors(cl.beta[t], alpha_side[t], f_side_n[t])
    return known, vec


def balanced_completion(beta: np.ndarray, known: np.ndarray, vec: np.ndarray,
                        g2_weight: np.ndarray, alpha_max: float) -> tuple[np.ndarray, np.ndarray]:
    """(f, alpha) of one disk's contacts: the known vectors, the others completed.

    Parameters
    ----------
    beta : (k,) rim angles, rad.
    known : (k,) bool; vec : (k, 2) the known force vectors (any unit).
    g2_weight : (k,) the disk's own G^2 split (reduced force units, >= 0), rescaled here by
        the ratio of the known magnitudes to their G^2 values (clipped to [1/4, 4]).
    alpha_max : bound on |alpha| of the completed contacts, rad.

    Returns
    -------
    f, alpha : (k,) magnitudes (same unit as ``vec``) and angles. The unknown contacts
    are the radial G^2 split plus the least-squares (minimum-norm) correction that
    balances the net force and torque of the disk; if all contacts are known, ``vec``.
    """
    k = beta.size
    f = np.hypot(vec[:, 0], vec[:, 1])
    alpha = np.arctan2(vec[:, 1], vec[:, 0]) - beta - np.pi
    alpha = np.mod(alpha + np.pi, 2 * np.pi) - np.pi
    unk = ~known
    if not unk.any():
        return f, alpha
    w = np.maximum(np.asarray(g2_weight, float), 0.0)
    wk = w[known].sum()
    c = float(np.clip(f[known].sum() / wk, 0.25, 4.0)) if wk > 0 else 1.0
    if not w[unk].any():
        w = np.full(k, f[known].mean() / c if known.any() else 1.0)
    u = np.flatnonzero(unk)
    e = -np.c_[np.cos(beta[u]), np.sin(beta[u])]  # inward normals
    v0 = c * w[u, None] * e
    nx, ny = np.cos(beta), np.sin(beta)
    # balance rows on the unknown vectors: sum v = -sum known, sum n x v = -torque known
    a = np.zeros((3, 2 * u.size))
    a[0, 0::2] = 1.0
    a[1, 1::2] = 1.0
    a[2, 0::2] = -ny[u]
    a[2, 1::2] = nx[u]
    kv = vec[known]
    b = -np.r_[kv.sum(axis=0), np.sum(nx[known] * kv[:, 1] - ny[known] * kv[:, 0])]
    x0 = v0.ravel()
    v = (x0 + np.linalg.pinv(a) @ (b - a @ x0)).reshape(-1, 2)
    fu = np.einsum("ij,ij->i", v, e)  # along the inward normal: >0 compression
    au = np.arctan2(np.einsum("ij,ij->i", v, np.c_[-e[:, 1], e[:, 0]]), fu)
    floor = 0.05 * max(float(np.mean(f[known])) if known.any() else 0.0,
                       float(c * w[u].mean()), 1e-12)
    pull = fu <= 0  # balance would need a pulling force: fall back to the radial split
    f[u] = np.where(pull, np.maximum(c * w[u], floor), np.maximum(np.hypot(*v.T), floor))
    alpha[u] = np.where(pull, 0.0, np.clip(au, -alpha_max, alpha_max))
    return f, alpha


def neighbour_pass(out: dict, cl: ContactList, crops: list, radius_px: np.ndarray,
                   fracs: np.ndarray, rim_frac: float, g2_guess: list, unit: np.ndarray,
                   settings: SolverSettings, max_residual: float, rounds: int = 2,
                   restarts: int | None = None,
                   intensity: np.ndarray | None = None) -> dict:
    """Re-solve the failed disks of a :func:`solve_batch` result from third-law guesses.

    ``out`` is updated in place (``ft``, ``alpha``, ``scale``, ``offset``, ``residual``
    of the disks whose new fit has a lower residual). ``g2_guess``: per-disk G^2 split
    (reduced forces); ``unit``: (n,) N per reduced force unit; ``restarts``: solver
    restarts in this pass (None: ``settings.n_restarts``); ``intensity`` (n, 2): the
    disks' intensity scale and offset (:attr:`~.solver.DiskBatch.intensity`). Returns
    counts per round: ``tried``, ``improved``, ``recovered`` (now at or below ``max_residual``).
    """
    s = settings if restarts is None else replace(settings, n_restarts=int(restarts))
    ncon = np.bincount(cl.disk, minlength=len(crops))[:len(crops)] if cl.disk.size else \
        np.zeros(len(crops), int)
    seen: dict[int, frozenset] = {}
    stats = []
    for _ in range(max(int(rounds), 0)):
        res = out["residual"]
        ok = np.isfinite(res) & (res <= max_residual)
        f_side, a_side = _sides(out, cl, unit)
        known, vec = third_law_vectors(cl, f_side, a_side, ok)
        todo, ft0, al0 = [], [], []
        for i in np.flatnonzero(~ok & (ncon > 0)):
            sides = cl.of(i)
            key = frozenset(sides[known[sides]].tolist())
            if not key or seen.get(i) == key:  # no neighbour, or nothing new since last try
                continue
            seen[i] = key
            f, a = balanced_completion(cl.beta[sides], known[sides], vec[sides],
                                       np.asarray(g2_guess[i], float), s.alpha_max)
            todo.append(i)
            ft0.append(np.maximum(f / unit[i], 1e-3))
            al0.append(a)
        if not todo:
            break
        idx = np.asarray(todo, int)
        batch = pack_batch([crops[i] for i in idx], radius_px[idx], fracs[idx],
                           [cl.beta[cl.of(i)] for i in idx], rim_frac, ft0, al0,
                           np.ones(idx.size, bool),
                           None if intensity is None else intensity[idx])
        new = solve_batch(batch, s)
        r_old = np.where(np.isfinite(res[idx]), res[idx], np.inf)
        better = np.isfinite(new["residual"]) & (new["residual"] < r_old)
        for row in np.flatnonzero(better):
            i, k = idx[row], ncon[idx[row]]
            out["ft"][i, :k] = new["ft"][row, :k]
            out["alpha"][i, :k] = new["alpha"][row, :k]
            for key in ("scale", "offset", "residual"):
                out[key][i] = new[key][row]
        stats.append({"tried": int(idx.size), "improved": int(better.sum()),
                      "recovered": int((better & (new["residual"] <= max_residual)).sum())})
    return {"rounds": stats}


def _sides(out: dict, cl: ContactList, unit: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One-sided (f in N, alpha) of every contact side from a batch result."""
    d, col = cl.disk, cl.rank()
    return out["ft"][d, col] * unit[d], out["alpha"][d, col]
