"""Many linear closed loops on one road, advanced together in one vectorised time loop.

A sweep (gains x variants) is ``S`` linear loops of the same shape (``n`` states,
``n_w`` wheels) driven by the same road velocities ``w_k``.  Stacking their
closed-loop matrices::

    Acl_s = Phi_s + Gamma_u,s K_s,        Bcl_s = Gamma_r,s + Gamma_u,s Kr_s
    x_{k+1} = [Acl | Bcl]_s [x_k; w_k]                       (all s at once, np.matmul)

the loop over time is run once for all ``s``.  States are kept for one time chunk
only; per chunk the outputs ::

    y_k = (C + Du K)_s x_k + (Dr + Du Kr)_s w_k

come from one batched matmul, and the metrics are accumulated without keeping the
time series: the sum of ``y^2`` of every output, and the ISO 2631-1 Wk-weighted
body acceleration filtered along the chunk's time axis with the filter state
``zi`` carried from chunk to chunk (the same causal, zero-initial-state filter as
:func:`hil_suspension.plant.weighting.wk_filter`).  The result equals :func:`hil_suspension.sim.offline.simulate`
followed by :func:`hil_suspension.plant.metrics.rms` / :func:`hil_suspension.plant.weighting.wk_rms` to round-off.

That stepped path is today's reference (``method="stepped"``). By default (``method="auto"``)
each loop gets the fastest exact method that applies, and the result says which
(``result["method"]``, with ``result["notes"]`` for every fallback):

``closed_form``
    a linear loop: every sum of squares from the road's autocorrelation, one FFT per road
    (:mod:`hil_suspension.sim.closed_form`); needs a well-conditioned eigenbasis.
``compiled``
    a built-in law with semi-active clipping or a force limit, stepped by numba in modal form
    (:mod:`hil_suspension.sim.compiled`); needs the ``fast`` extra.
``stepped``
    a linear loop whose eigenbasis is ill-conditioned, in the vectorised time loop above.
``python``
    any other loop: :func:`hil_suspension.sim.offline.simulate` one at a time.

Unstable loops (per their :class:`hil_suspension.sim.offline.Stability`) are never stepped:
their metrics are NaN, ``stable`` is False and their method is ``""``.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np
from scipy.signal import sosfilt

from hil_suspension.dbc.errors import HilError
from hil_suspension.plant.weighting import wk_sos

from hil_suspension.sim import closed_form, compiled
from hil_suspension.sim.offline import ClosedLoop, UnstableError, road_velocity, simulate

#: Samples per time chunk: (S, chunk, n) doubles are held at once.
DEFAULT_CHUNK = 2048

WK_KEY = "body_accel_wk_rms"
WK_OUTPUT = "body_accel"

#: what ``method`` takes
METHODS = ("auto", "closed_form", "compiled", "stepped", "python")


class BatchError(HilError, ValueError):
    """Loops that cannot be run together, or a bad road or output name."""


def plant_output(loop: ClosedLoop, name: str):
    """The plant output ``name`` of ``loop`` (:class:`BatchError` naming the known ones if none)."""
    outs = loop.plant.outputs
    if name in outs:
        return outs[name]
    try:
        return loop.vehicle.output(name)
    except KeyError as exc:
        raise BatchError(str(exc.args[0])) from None


def closed_loop_matrices(loop: ClosedLoop) -> tuple[np.ndarray, np.ndarray]:
    """``Acl = Phi + Gamma_u K`` and ``Bcl = Gamma_r + Gamma_u Kr`` of a linear loop."""
    return loop.Phi + loop.Gamma_u @ loop.K, loop.Gamma_r + loop.Gamma_u @ loop.Kr


def output_matrices(loop: ClosedLoop, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``C + Du K`` (``(p, n)``) and ``Dr + Du Kr`` (``(p, n_w)``) of the named outputs."""
    rows_x, rows_w = [], []
    for name in names:
        o = plant_output(loop, name)
        rows_x.append(o.C + o.Du @ loop.K)  # y = C x + Du (K x + Kr w) + Dr w
        rows_w.append(o.Dr + o.Du @ loop.Kr)
    return np.array(rows_x), np.array(rows_w)


def _check(loops: Sequence[ClosedLoop], zr: np.ndarray, linear: bool = True) -> tuple[int, int, float]:
    if not loops:
        raise BatchError("simulate_batch: expected at least one closed loop, got none")
    first = loops[0]
    n, dt, nw = first.plant.n_states, first.dt, first.Gamma_r.shape[1]
    for i, loop in enumerate(loops):
        if linear and not loop.is_linear:
            raise BatchError(f"loop {i}: only linear laws without force limits can be batched "
                             f"(law {loop.law!r})")
        if loop.plant.n_states != n or loop.Gamma_r.shape[1] != nw:
            raise BatchError(f"loop {i}: expected {n} states and {nw} wheel(s) like loop 0, "
                             f"got {loop.plant.n_states} and {loop.Gamma_r.shape[1]}")
        if loop.dt != dt:
            raise BatchError(f"loop {i}: expected dt = {dt} s like loop 0, got {loop.dt}")
    if zr.ndim != 2 or zr.shape[0] != nw or zr.shape[1] < 2:
        raise BatchError(f"road profiles: expected shape ({nw}, N+1) with N >= 1, got {zr.shape}")
    return n, nw, dt


def simulate_batch(
    loops: Sequence[ClosedLoop],
    zr: np.ndarray,
    outputs: Sequence[str],
    chunk: int = DEFAULT_CHUNK,
    progress: Callable[[int], None] | None = None,
    method: str = "auto",
) -> dict[str, Any]:
    """RMS of ``outputs`` for every loop in ``loops`` on the road profiles ``zr``.

    Parameters
    ----------
    loops : sequence of ClosedLoop
        Loops with the same number of states, wheels and ``dt``; linear ones
        (``loop.is_linear``) only for ``method="stepped"`` or ``"closed_form"``.
    zr : ndarray, shape (n_wheels, N+1)
        Road displacement under each wheel, m; ``N`` samples are simulated, as
        :func:`hil_suspension.sim.offline.simulate` does.
    outputs : sequence of str
        Output names of the plant (``plant.model`` names, e.g. ``tire_deflection_front``).
    chunk : int
        Time samples per chunk of the stepped path.
    progress : callable, optional
        Called with the number of samples done (e.g. ``tqdm.update``): after each chunk of the
        stepped path, else once with all of them.
    method : str
        One of :data:`METHODS`: ``"auto"`` chooses per loop (see the module's text); any other
        runs every loop that way or raises :class:`BatchError` for one it cannot run.

    Returns
    -------
    dict of str to ndarray, each shape (S,)
        ``result[name]`` is ``sqrt(mean(y^2))`` of that output; ``result['body_accel_wk_rms']``
        the Wk-weighted RMS body acceleration; ``result['stable']`` (bool) the loops'
        stability; ``result['method']`` (str) how each loop was run, and ``result['notes']``
        (a list of str) why any loop was not run the fastest way.  Unstable loops get NaN and
        are not simulated.
    """
    if method not in METHODS:
        raise BatchError(f"method {method!r}: expected one of {', '.join(METHODS)}")
    zr = np.atleast_2d(np.asarray(zr, dtype=float))
    _check(loops, zr, linear=method in ("stepped", "closed_form"))
    names = list(dict.fromkeys(outputs))
    for name in names:
        plant_output(loops[0], name)
    if method == "stepped":
        result = stepped_batch(loops, zr, names, chunk, progress)
        result["method"] = np.where(result["stable"], "stepped", "")
        result["notes"] = []
        return result
    S, N = len(loops), zr.shape[1] - 1
    stable = np.array([bool(loop.stability.stable) for loop in loops])
    result: dict[str, Any] = {name: np.full(S, np.nan) for name in names}
    result[WK_KEY] = np.full(S, np.nan)
    result["stable"] = stable
    result["method"] = np.full(S, "", dtype=object)
    notes: list[str] = []
    W = road_velocity(zr, loops[0].dt)
    cols = [WK_OUTPUT] + [nm for nm in names if nm != WK_OUTPUT]
    linear = [i for i in np.flatnonzero(stable) if loops[i].is_linear and method in ("auto", "closed_form")]
    rest = [i for i in np.flatnonzero(stable) if i not in set(linear)]

    def put(i: int, sums: np.ndarray, wk: float, how: str) -> None:
        for c, name in enumerate(cols):
            if name in result:
                result[name][i] = np.sqrt(sums[c] / N)
        result[WK_KEY][i] = np.sqrt(wk / N)
        result["method"][i] = how

    if linear:
        systems = [closed_loop_matrices(loops[i]) + output_matrices(loops[i], cols) for i in linear]
        sums, solved = closed_form.sums_of_squares(systems, W, loops[0].dt)
        missed = [i for i, ok in zip(linear, solved) if not ok]
        for i, ok, row in zip(linear, solved, sums):
            if ok:
                put(i, row[:-1], row[-1], "closed_form")
        if missed and method == "closed_form":
            raise BatchError(f"loop {missed[0]}: eigenbasis too ill-conditioned for the closed form")
        if missed:
            notes.append(f"{len(missed)} linear loop(s) stepped: eigenbasis too ill-conditioned for the closed form")
            sub = stepped_batch([loops[i] for i in missed], zr, names, chunk)
            for j, i in enumerate(missed):
                for key in names + [WK_KEY]:
                    result[key][i] = sub[key][j]
                result["method"][i] = "stepped"
    if rest:
        _nonlinear(loops, rest, W, zr, cols, method, notes, put)
    result["notes"] = notes
    if progress is not None:
        progress(N)
    return result


def _nonlinear(loops: Sequence[ClosedLoop], idx: Sequence[int], W: np.ndarray, zr: np.ndarray, cols: list[str],
               method: str, notes: list[str], put: Callable[[int, np.ndarray, float, str], None]) -> None:
    """Loops ``idx`` compiled where they can be (:mod:`hil_suspension.sim.compiled`), else one at a time
    through :func:`hil_suspension.sim.offline.simulate`; each fallback's reason added to ``notes``."""
    from hil_suspension.plant.metrics import rms
    from hil_suspension.plant.weighting import wk_rms

    reasons: dict[str, int] = {}
    todo = list(idx)
    if method in ("auto", "compiled"):
        fast = [i for i in idx if compiled.why_not(loops[i]) is None]
        if fast:
            rows = [np.array([np.concatenate([np.ravel(o.C), np.ravel(o.Du), np.ravel(o.Dr)])
                              for o in (plant_output(loops[i], name) for name in cols)]) for i in fast]
            try:
                sums, wk, done = compiled.sums_of_squares([loops[i] for i in fast], W, rows)
            except UnstableError as exc:
                raise BatchError(str(exc)) from None
            for j, i in enumerate(fast):
                if done[j]:
                    put(i, sums[j], wk[j], "compiled")
                    todo.remove(i)
                else:
                    reasons["modal basis ill-conditioned"] = reasons.get("modal basis ill-conditioned", 0) + 1
    N = W.shape[1]
    for i in todo:
        loop = loops[i]
        why = compiled.why_not(loop) if method in ("auto", "compiled") else None
        if method == "compiled":
            raise BatchError(f"loop {i}: cannot be compiled: {why or 'modal basis ill-conditioned'}")
        if why is not None:
            reasons[why] = reasons.get(why, 0) + 1
        try:
            res = simulate(loop, zr, cols)
        except UnstableError as exc:
            raise BatchError(f"loop {i}: {exc}") from None
        put(i, np.array([rms(res[c]) ** 2 * N for c in cols]), wk_rms(res[WK_OUTPUT], 1.0 / loop.dt, settle=0.0) ** 2 * N,
            "python")
    notes.extend(f"{count} nonlinear loop(s) stepped in Python: {why}" for why, count in reasons.items())


def stepped_batch(
    loops: Sequence[ClosedLoop],
    zr: np.ndarray,
    names: Sequence[str],
    chunk: int = DEFAULT_CHUNK,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Today's reference path: linear ``loops`` advanced together in one vectorised time loop
    (the module's text), ``(S, chunk, n)`` states at a time; the result of :func:`simulate_batch`
    without ``method`` and ``notes``."""
    n, nw, dt = _check(loops, zr)
    chunk = int(chunk)
    if chunk < 1:
        raise BatchError(f"chunk must be >= 1 sample, got {chunk}")
    S = len(loops)
    stable = np.array([bool(loop.stability.stable) for loop in loops])
    result = {name: np.full(S, np.nan) for name in names}
    result[WK_KEY] = np.full(S, np.nan)
    result["stable"] = stable
    idx = np.flatnonzero(stable)
    if idx.size == 0:
        return result

    W = road_velocity(zr, dt)  # (nw, N): w_k held over step k
    N = W.shape[1]
    run = [loops[i] for i in idx]
    Ss = len(run)
    # the Wk filter needs body_accel: computed as output column 0 whether asked for or not
    cols = [WK_OUTPUT] + [nm for nm in names if nm != WK_OUTPUT]
    p = len(cols)
    # x_{k+1} = [Acl | Bcl] [x_k; w_k]
    M = np.empty((Ss, n, n + nw))
    Cy_t = np.empty((Ss, n, p))  # (C + Du K)^T, for Y = X Cy^T + W^T Dy^T
    Dy_t = np.empty((Ss, nw, p))
    for j, loop in enumerate(run):
        Acl, Bcl = closed_loop_matrices(loop)
        M[j, :, :n], M[j, :, n:] = Acl, Bcl
        Cx, Cw = output_matrices(loop, cols)
        Cy_t[j], Dy_t[j] = Cx.T, Cw.T

    sos = wk_sos(1.0 / dt)
    zi = np.zeros((sos.shape[0], Ss, 2))  # sosfilt state for x of shape (Ss, L), axis=1
    sumsq = np.zeros((Ss, p))
    wk_sumsq = np.zeros(Ss)

    # chunk buffer of [x_k; w_k] rows, k = k0 .. k0+L; row 0 carries the state in
    Z = np.zeros((Ss, min(chunk, N) + 1, n + nw))
    x = np.zeros((Ss, n))  # x_0 = 0
    for k0 in range(0, N, chunk):
        L = min(chunk, N - k0)
        Wc = W[:, k0:k0 + L]
        Z[:, 0, :n] = x
        Z[:, :L, n:] = Wc.T
        for j in range(L):
            # x_{k+1} = [Acl | Bcl] [x_k; w_k], written straight into the next row
            np.matmul(M, Z[:, j, :, None], out=Z[:, j + 1, :n, None])
        x = Z[:, L, :n].copy()
        Xc = Z[:, :L, :n]
        # y_k = (C + Du K) x_k + (Dr + Du Kr) w_k for the whole chunk, (Ss, L, p)
        Y = np.matmul(Xc, Cy_t)
        Y += np.matmul(Wc.T, Dy_t)
        sumsq += np.einsum("slp,slp->sp", Y, Y)
        aw, zi = sosfilt(sos, Y[:, :, 0], axis=1, zi=zi)
        wk_sumsq += np.einsum("sl,sl->s", aw, aw)
        if progress is not None:
            progress(L)
    if not np.all(np.isfinite(x)):
        raise BatchError("a loop reported stable produced non-finite states")

    rms = np.sqrt(sumsq / N)
    for c, name in enumerate(cols):
        if name in result:
            result[name][idx] = rms[:, c]
    result[WK_KEY][idx] = np.sqrt(wk_sumsq / N)
    return result


def metric_outputs(loop: ClosedLoop) -> list[str]:
    """Outputs :func:`batch_metrics` needs for ``loop``'s vehicle."""
    v = loop.vehicle
    names = ["body_accel"] + (["pitch_accel"] if "pitch_accel" in v.outputs else [])
    for c in v.corners:
        if v.n_corners > 1:
            names.append(f"body_accel_{c}")
        names += [f"tire_deflection_{c}", f"tire_load_{c}", f"susp_deflection_{c}"]
    return names


def batch_metrics(loops: Sequence[ClosedLoop], result: dict[str, np.ndarray]) -> list[dict[str, float] | None]:
    """Per loop, the :func:`hil_suspension.plant.metrics.vehicle_metrics` names of the outputs ``result`` holds.

    ``None`` for an unstable loop.  Per-corner Wk values are not computed by the batch
    (only ``body_accel`` is Wk-weighted).
    """
    out: list[dict[str, float] | None] = []
    for i, loop in enumerate(loops):
        if not result["stable"][i]:
            out.append(None)
            continue
        v = loop.vehicle
        m = {WK_KEY: float(result[WK_KEY][i])}
        if "body_accel" in result:
            m["body_accel_rms"] = float(result["body_accel"][i])
        if "pitch_accel" in result:
            m["pitch_accel_rms"] = float(result["pitch_accel"][i])
        single = v.n_corners == 1
        for c, load in zip(v.corners, v.static_loads):
            sfx = "" if single else f"_{c}"
            pairs = [(f"tire_deflection_{c}", f"tire_deflection_rms{sfx}", 1.0),
                     (f"tire_load_{c}", f"dynamic_tire_load_ratio{sfx}", 1.0 / float(load)),
                     (f"susp_deflection_{c}", f"susp_travel_rms{sfx}", 1.0)]
            if not single:
                pairs.insert(0, (f"body_accel_{c}", f"body_accel_rms{sfx}", 1.0))
            for output, key, scale in pairs:
                if output in result:
                    m[key] = float(result[output][i]) * scale
        out.append(m)
    return out
