"""The coefficient file: the versioned, self-describing contract between offline and online.

Its fields (``format``, ``version``, ``conventions``, ``spec``, ``mode``, ``variables``, ``W``,
``Y``, the certified scalars, the synthesis record and a ``digest``) are written by
:func:`to_dict` and read, each checked, by :func:`read`; :func:`read_json` reads the file.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from pathlib import Path

import numpy as np

from ..errors import ArccmError, MetricFileError
from ..limits import exceeded, limit, read_bounded
from ..model.spec import parse_spec
from ..registry import MODES

FORMAT = "arccm-metric"
VERSION = 1
CONVENTIONS = {
    "lam": "lam is the distance rate; the energy decays at 2*lam; C1 uses 2*lam",
    "C1": "-d_F W + He(A W + B Y) + 2 lam W + (1/gamma) D D^T <= 0, F = f + D theta (u = 0)",
    "C1-R": "C1 with W, Y at theta_hat and F, A at any vartheta in Theta with "
    "|theta_hat_i - vartheta_i| <= estimation_error_i (rigorous mode)",
    "C2": "W does not change along the columns of B (constant B): W is a polynomial in the "
    "unactuated coordinates; with spec metric.c2 = weak only the unactuated block W_UU is, "
    "C1 is imposed in the B_perp form (its UU block, no Y) and the feedback is min-norm",
    "C3": "-mu W <= dW/dtheta_i <= mu W for each metric parameter",
    "bounds": "w_lo I <= W <= w_hi I",
    "gamma": "gamma = alpha^2 = 1/beta",
    "Y": "Y.form matched_cancellation: Y = -B_R^{-1} (Z + c/2 [0 I]) with Z the actuated rows R "
    "of the C1 terms at theta_hat, (R,R) block halved (c = Y.matched_damping); B_R = rows R of "
    "B, invertible; with Y.coordinates (B acting on more than m rows) this holds in z = T x, "
    "Q_z = T Q T^T, and Y = Y_z T^-T; W is stored in x. Y.form polynomial: Y = sum_t "
    "(x, theta)^monomials_t coefficients_t (m x n each)",
    "dW_dx": "dW_dx[..., k, i, j] = dW_ij / dx_k",
}
REQUIRED = (
    "format",
    "version",
    "spec",
    "mode",
    "variables",
    "W",
    "lam",
    "mu",
    "gamma",
    "w_lo",
    "w_hi",
)
MAX_EXPONENT = 64
#: "none": weak C2, no Y (the min-norm feedback); "polynomial": [metric] feedback = "polynomial"
Y_FORMS = ("matched_cancellation", "polynomial", "none")


def to_dict(metric) -> dict:
    """The coefficient file's content (a copy: changing it leaves the metric intact)."""
    rec = copy.deepcopy(metric.record)
    rec.update(
        format=FORMAT,
        version=VERSION,
        conventions=CONVENTIONS,
        mode=metric.mode,
        spec=copy.deepcopy(metric.spec.raw),
        variables=metric.spec.states + list(metric.spec.parameters),
        W={"monomials": metric.exps.tolist(), "coefficients": metric.coefficients.tolist()},
        Y={"form": "none", "why": "weak C2: the min-norm feedback (no Y)"}
        if metric.c2 == "weak"
        else {
            "form": "matched_cancellation" if metric.Y_terms is None else "polynomial",
            "matched_damping": metric.matched_damping,
            **(
                {}
                if metric.Y_terms is None
                else {
                    "monomials": metric.Y_terms[0].tolist(),
                    "coefficients": metric.Y_terms[1].tolist(),
                }
            ),
            "coordinates": metric.spec.coordinates.record(metric.spec.states)
            if metric.spec.coordinates is not None
            else {
                "method": "none: B acts on the m rows R",
                "rows": [metric.spec.states[i] for i in metric.actuated],
            },
        },
        lam=metric.lam,
        mu=metric.mu,
        gamma=metric.gamma,
        beta=metric.beta,
        w_lo=metric.w_lo,
        w_hi=metric.w_hi,
    )
    rec.pop("digest", None)
    rec["digest"] = {"algorithm": "sha256", "value": digest(rec)}
    return rec


def read(data: dict, source: str = "metric"):
    """(spec, W's exponents, W's coefficients, the other constructor fields, why the file is
    uncertified or None) from a coefficient file's content; every check names the field."""
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise MetricFileError(f'{source}: not an arccm metric file (no "format": "{FORMAT}")')
    if data.get("version") != VERSION:
        version = data.get("version")
        newer = isinstance(version, int) and not isinstance(version, bool) and version > VERSION
        raise MetricFileError(
            f"{source}: file version {version!r}, this arccm reads version {VERSION}; "
            + (
                "the file was written by a newer arccm: upgrade arccm (pip install -U arccm)"
                if newer
                else "re-run 'arccm synthesize' to regenerate it"
            )
        )
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise MetricFileError(f"{source}: missing field(s) {missing}; the file is incomplete")
    if not isinstance(data["spec"], dict):
        raise MetricFileError(f"{source}: 'spec' must be the embedded spec (an object)")
    if not isinstance(data["mode"], str):
        raise MetricFileError(f"{source}: 'mode' must be a string")
    try:
        spec = parse_spec(dict(data["spec"]), f"{source} (embedded spec)")
    except ArccmError as exc:
        raise MetricFileError(str(exc)) from None
    W = data["W"]
    try:
        if not isinstance(W, dict):
            raise TypeError("W must be an object with monomials and coefficients")
        raw = np.array(W["monomials"], dtype=float)
        if not (np.all(np.isfinite(raw)) and np.all(raw == np.round(raw))):
            raise ValueError("W monomials must be whole numbers")
        if raw.size and (raw.min() < 0 or raw.max() > MAX_EXPONENT):
            raise ValueError(f"W exponents must lie in [0, {MAX_EXPONENT}]")
        exps = raw.astype(np.int64)
        coef = np.array(W["coefficients"], dtype=float)
        for k in ("lam", "mu", "gamma", "w_lo", "w_hi"):
            if isinstance(data[k], bool) or not isinstance(data[k], int | float):
                raise TypeError(f"{k} must be a number, got {data[k]!r}")
        scalars = {k: float(data[k]) for k in ("lam", "mu", "gamma", "w_lo", "w_hi")}
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise MetricFileError(f"{source}: malformed W or scalar fields ({exc})") from None
    nv = spec.n + spec.p
    if exps.ndim != 2 or exps.shape[1] != nv or coef.shape != (exps.shape[0], spec.n, spec.n):
        raise MetricFileError(f"{source}: W monomials/coefficients do not match the embedded spec")
    if not np.all(np.isfinite(coef)) or not all(math.isfinite(v) for v in scalars.values()):
        raise MetricFileError(f"{source}: non-finite numbers in the coefficients or scalars")
    _check_terms(exps, coef, spec, source)
    coef = 0.5 * (coef + np.swapaxes(coef, 1, 2))  # both triangles identical from here on
    v = scalars
    if not (v["lam"] > 0 and v["mu"] >= 0 and 0 < v["w_lo"] < v["w_hi"]):
        raise MetricFileError(f"{source}: need lam > 0, mu >= 0 and 0 < w_lo < w_hi")
    if not (v["gamma"] > 0 or (spec.p == 0 and v["gamma"] == 0)):
        raise MetricFileError(f"{source}: gamma = {v['gamma']:g} must be > 0")
    if data["variables"] != spec.states + list(spec.parameters):
        raise MetricFileError(f"{source}: 'variables' does not match the embedded spec")
    if data["mode"] not in MODES.names():
        raise MetricFileError(f"{source}: mode {data['mode']!r} is not one of {MODES.names()}")
    c, feedback = _read_Y(data.get("Y"), spec, source)
    err = data.get("estimation_error", {})
    if not (
        isinstance(err, dict)
        and set(err) <= set(spec.parameters)
        and all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in err.values())
    ):
        raise MetricFileError(
            f"{source}: estimation_error must map parameters of the spec to numbers > 0"
        )
    record = {k: v for k, v in data.items() if k not in ("W", "Y")}
    fields = dict(mode=data["mode"], matched_damping=c, record=record, feedback=feedback, **scalars)
    return spec, exps, coef, fields, _digest_problem(data)


def _read_Y(Y, spec, source: str) -> tuple[float, tuple | None]:
    """The Y record: a form this arccm evaluates, matching the spec's C2 and feedback, with its
    matched damping c, its polynomial's (exponents, coefficients) or None, and the change of
    coordinates the spec's B needs."""
    if not isinstance(Y, dict) or Y.get("form") not in Y_FORMS:
        form = Y.get("form") if isinstance(Y, dict) else Y
        raise MetricFileError(
            f"{source}: Y form {form!r} is not one this arccm evaluates {list(Y_FORMS)}"
        )
    if Y["form"] != spec.feedback:
        raise MetricFileError(
            f"{source}: Y form {Y['form']!r} does not match the embedded spec's C2 and feedback "
            f"({spec.feedback}); the file is not one arccm wrote"
        )
    c = Y.get("matched_damping", 1.0 if Y["form"] == "none" else None)
    if not (
        isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) and c >= 0
    ):
        raise MetricFileError(f"{source}: Y.matched_damping must be a number >= 0, got {c!r}")
    if Y["form"] != "none":
        _check_coordinates(Y.get("coordinates"), spec.coordinates, source)
    if Y["form"] != "polynomial":
        return float(c), None
    try:
        raw = np.array(Y["monomials"], dtype=float)
        coef = np.array(Y["coefficients"], dtype=float)
        if not (np.all(np.isfinite(raw)) and np.all(raw == np.round(raw))):
            raise ValueError("Y monomials must be whole numbers")
        if raw.size and (raw.min() < 0 or raw.max() > MAX_EXPONENT):
            raise ValueError(f"Y exponents must lie in [0, {MAX_EXPONENT}]")
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise MetricFileError(f"{source}: malformed Y ({exc})") from None
    exps = raw.astype(np.int64)
    shape = (len(exps), spec.m, spec.n)
    if exps.ndim != 2 or exps.shape[1] != spec.n + spec.p or coef.shape != shape:
        raise MetricFileError(f"{source}: Y monomials/coefficients do not match the embedded spec")
    if len(exps) > limit("metric_monomials") or not np.all(np.isfinite(coef)):
        raise MetricFileError(f"{source}: Y has too many terms or non-finite coefficients")
    return float(c), (exps, coef)


def digest(data: dict) -> str:
    """SHA-256 of the file's content without its ``digest`` field, as canonical JSON (sorted
    keys, no spaces, floats in shortest round-trip form). It ties the certified figures to W,
    Y and the spec: an edit that does not recompute it makes the file "uncertified". It is an
    integrity check, not a signature (anyone can recompute it)."""
    body = {k: v for k, v in data.items() if k != "digest"}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def _digest_problem(data: dict) -> str | None:
    """None if the file's digest matches its content, else why the file is uncertified."""
    recorded = data.get("digest")
    if recorded is None:
        return "it has no digest (written by an older arccm, or by hand)"
    if not isinstance(recorded, dict) or recorded.get("algorithm") != "sha256":
        return "its digest is not a sha256 record"
    try:
        actual = digest(data)
    except (TypeError, ValueError):
        return "its content cannot be digested (non-finite numbers?)"
    if recorded.get("value") != actual:
        return "its content does not match its digest: it was changed after synthesis"
    return None


def _check_terms(exps, coef, spec, source: str) -> None:
    """W's terms: not too many, no monomial twice, symmetric coefficients, and (B acting on m
    rows) no actuated state in any monomial — C2 in its strong form, exactly."""
    if len(exps) > limit("metric_monomials"):
        raise MetricFileError(f"{source}: W {exceeded('metric_monomials', len(exps))}")
    if len(np.unique(exps, axis=0)) != len(exps):
        raise MetricFileError(
            f"{source}: W lists a monomial more than once; the file is not one arccm wrote"
        )
    scale = float(np.abs(coef).max(initial=0.0))
    asym = float(np.abs(coef - np.swapaxes(coef, 1, 2)).max(initial=0.0))
    if asym > 1e-9 * (1.0 + scale):
        raise MetricFileError(
            f"{source}: W is not symmetric (its coefficients differ from their transposes by "
            f"{asym:.3g}); the file is corrupted"
        )
    if spec.coordinates is None and spec.actuated:
        moves = exps[:, spec.actuated].any(axis=1)
        U = spec.unactuated
        if spec.metric.c2 == "weak":  # only W_UU must not depend on the actuated states
            moves &= np.abs(coef[:, U][:, :, U]).max(axis=(1, 2), initial=0.0) > 0
        if moves.any():
            state = spec.states[spec.actuated[int(np.nonzero(exps[moves][0, spec.actuated])[0][0])]]
            block = "W's unactuated block depends" if spec.metric.c2 == "weak" else "W depends"
            raise MetricFileError(
                f"{source}: {block} on the actuated state {state}, which C2 forbids; the "
                "file is not one arccm wrote"
            )


def _check_coordinates(recorded, coords, source: str) -> None:
    """Y.coordinates must carry the T the embedded spec's B needs (none when B acts on m rows;
    the key is absent in files written before it existed)."""
    recorded = {} if recorded is None else recorded
    try:
        ok = isinstance(recorded, dict) and ("T" in recorded) == (coords is not None)
        if ok and coords is not None:
            T = np.array(recorded["T"], dtype=float)
            ok = T.shape == coords.T.shape and np.allclose(T, coords.T, atol=1e-12)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise MetricFileError(
            f"{source}: Y.coordinates does not match the change of coordinates the embedded "
            "spec's B needs; re-run 'arccm synthesize'"
        )


def read_json(path: str | Path) -> dict:
    """A coefficient file's JSON, with a clear error for a missing, binary, corrupted or
    duplicate-keyed file (the content is checked by :func:`read`)."""
    path = Path(path)
    try:
        text = read_bounded(path, "metric_bytes")
    except FileNotFoundError:
        raise MetricFileError(f"{path}: metric file not found") from None
    except UnicodeDecodeError:
        raise MetricFileError(
            f"{path}: not a text file (not UTF-8); is it a metric file?"
        ) from None
    except IsADirectoryError:
        raise MetricFileError(f"{path} is a folder, not a metric file") from None
    except OSError as exc:
        raise MetricFileError(f"{path}: cannot be read ({exc.strerror})") from None
    try:
        data = json.loads(text, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        if _looks_like_a_spec(path, text):
            raise MetricFileError(
                f"{path}: this is a system spec, not a metric file; run `arccm synthesize "
                f"{path} -o metric.json` first and give metric.json"
            ) from None
        raise MetricFileError(
            f"{path}: corrupted (not valid JSON: {exc.msg} at line {exc.lineno})"
        ) from None
    except (RecursionError, MemoryError):
        raise MetricFileError(f"{path}: nested too deeply to be a metric file") from None
    except _DuplicateKey as exc:
        raise MetricFileError(
            f"{path}: the key '{exc.args[0]}' appears twice in one object; the file is not one "
            "arccm wrote"
        ) from None
    return data


def _looks_like_a_spec(path, text: str) -> bool:
    """A TOML system spec: its suffix, or the tables every spec has."""
    if str(path).endswith(".toml"):
        return True
    return "[dynamics]" in text and "states" in text


class _DuplicateKey(ValueError):
    pass


def _unique_keys(pairs):
    out = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out
