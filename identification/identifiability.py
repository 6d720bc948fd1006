"""What the data determine, said in combinations (from the covariance at the optimum).

Single-key standard errors hide the common case of friction fitted on a limited range of speeds:
``fc``, ``cv`` and ``vs`` of one direction can trade against each other along a valley in which the
curve ``F(v)`` over the speeds the logs contain hardly changes.  Each key's error may look small
relative to its value while a combination of them is free.  This module

* decomposes the parameter covariance in **relative** coordinates (each key divided by its fitted
  value, so that eigenvalues are comparable) into its principal directions and names the
  directions whose standard deviation exceeds :data:`MAX_REL_SD_COMBINATION`, with the keys that
  load on them (:func:`poor_combinations`);
* for the friction of each direction, gives the speeds the logs contain and the standard error of
  the friction force ``F(v)`` over them (:func:`friction_bands`): what IS determined when the
  parameters are not.
"""
from __future__ import annotations

import numpy as np

from pneumaopt.models.qi2019 import stribeck_friction

#: a principal direction of the relative covariance with a standard deviation above this is poorly
#: determined (a 10 % move along it is within one standard error)
MAX_REL_SD_COMBINATION = 0.1
#: keys whose loading on such a direction exceeds this (of a unit vector) are named with it
LOADING = 0.25
#: friction keys per direction (qi2019)
FRICTION_KEYS = {"+y": ("fs_pos", "fc_pos", "cv_pos", "vs_pos"), "-y": ("fs_neg", "fc_neg", "cv_neg", "vs_neg")}


def relative_covariance(cov: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``cov`` [SI] as the covariance of ``θ_i / |θ̂_i|``."""
    d = 1.0 / np.where(np.abs(values) > 0, np.abs(values), 1.0)
    return cov * np.outer(d, d)


def poor_combinations(cov: np.ndarray, keys, values) -> list[dict]:
    """Principal directions of the relative covariance with a standard deviation above
    :data:`MAX_REL_SD_COMBINATION`, worst first: ``{"keys", "loadings", "rel_sd"}``; a direction on
    a single key is reported too (its key is then simply undetermined)."""
    keys = list(keys)
    R = relative_covariance(np.asarray(cov, dtype=float), np.asarray(values, dtype=float))
    if not np.all(np.isfinite(R)):
        bad = [k for i, k in enumerate(keys) if not np.isfinite(R[i, i])]
        return [{"keys": bad, "loadings": {k: 1.0 for k in bad}, "rel_sd": float("inf")}] if bad else []
    lam, V = np.linalg.eigh(0.5 * (R + R.T))
    out = []
    for j in np.argsort(lam)[::-1]:
        sd = float(np.sqrt(max(lam[j], 0.0)))
        if sd <= MAX_REL_SD_COMBINATION:
            break
        v = V[:, j] * np.sign(V[np.argmax(np.abs(V[:, j])), j])
        named = [i for i in np.argsort(-np.abs(v)) if abs(v[i]) >= LOADING]
        out.append({"keys": [keys[i] for i in named], "loadings": {keys[i]: round(float(v[i]), 3) for i in named},
                    "rel_sd": sd})
    return out


def friction_force(P: dict, v: np.ndarray, direction: str, exponent: float = 2.0) -> np.ndarray:
    """qi2019's moving friction (eq. 19) of one direction at speeds ``v`` [m/s] (signed), with the
    Stribeck term's ``exponent`` (the paper's 2; others: :mod:`identification.frictionlaw`): the
    model's own law evaluated with NumPy (:func:`pneumaopt.models.qi2019.stribeck_friction`)."""
    return stribeck_friction(v, 1 if direction == "+y" else -1, P, exponent, lib=np)


def friction_bands(params, keys, cov: np.ndarray, speeds: np.ndarray, law: dict | None = None) -> list[dict]:
    """Per direction with free friction keys: the speeds the logs contain (5–95 % of the moving
    samples) and the largest standard error [N] of ``F(v)`` over them: linearised in the keys with
    ``cov``, and, with the friction-law step's record ``law`` (:mod:`identification.frictionlaw`),
    the spread of ``F(v)`` under the other Stribeck exponents, each curve with its own law and
    refitted keys (``force_stderr_law_n``; ``cov`` must then leave that term out: a key's move
    along the family changes ``F(v)`` under the paper's law, not under its own)."""
    keys = list(keys)
    P = {k: float(getattr(params, k)) for k in params.keys()}
    out = []
    for direction, fk in FRICTION_KEYS.items():
        idx = [keys.index(k) for k in fk if k in keys]
        if not idx or getattr(params, "MODEL", "") != "qi2019":
            continue
        sel = speeds[speeds > 0.02] if direction == "+y" else speeds[speeds < -0.02]
        if sel.size < 20:
            continue
        lo, hi = np.percentile(np.abs(sel), [5, 95])
        sgn = 1.0 if direction == "+y" else -1.0
        v = sgn * np.linspace(lo, hi, 25)
        J = np.zeros((v.size, len(keys)))
        for i in idx:
            k = keys[i]
            h = 1e-6 * max(abs(P[k]), 1e-9)
            Pp = dict(P, **{k: P[k] + h})
            J[:, i] = (friction_force(Pp, v, direction) - friction_force(P, v, direction)) / h
        var = np.maximum(np.einsum("vi,ij,vj->v", J, cov, J), 0.0)
        row = {"direction": direction, "keys": [keys[i] for i in idx],
               "speeds_m_s": [round(float(sgn * lo), 3), round(float(sgn * hi), 3)],
               "force_stderr_stat_n": float(np.sqrt(var.max()))}
        fam = (law or {}).get("directions", {}).get(direction)
        if fam:
            from .frictionlaw import curve_spread
            var_law = curve_spread(P, fam, v, direction, law["exponents"]) ** 2
            row["force_stderr_law_n"] = float(np.sqrt(var_law.max()))
            var = var + var_law
        row["force_stderr_n"] = float(np.sqrt(var.max()))
        out.append(row)
    return out


def describe(combo: dict, bands: list[dict]) -> str:
    """A sentence for people about a poorly determined combination (and what is determined)."""
    ks = combo["keys"]
    txt = (f"{', '.join(ks)}: a combination is not determined by these logs (it can move by "
           f"{combo['rel_sd']:.0%} of the values within one standard error)")
    for b in bands:
        if set(ks) <= set(b["keys"]) or (len(set(ks) & set(b["keys"])) >= 2):
            lo, hi = b["speeds_m_s"]
            txt += (f"; only the friction F(v) on {lo:+.2f}…{hi:+.2f} m/s is determined, "
                    f"±{b['force_stderr_n']:.2g} N")
            break
    if any(k.startswith(("fs_", "fc_", "cv_", "vs_")) for k in ks):
        txt += (". Add a log that moves the piston over a wider range of speeds in that direction "
                "(`pneumaopt design` proposes one), fix one of the keys, or give it a prior")
    else:
        txt += ". Add an experiment that excites these keys separately, or fix one of them"
    return txt + "."
