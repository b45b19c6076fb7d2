"""State estimation for MPC: observers, Kalman gains and the default disturbance models.

* Luenberger observer by pole placement (2-21, 2-22), via :func:`scipy.signal.place_poles`.
* Kalman gain by the Riccati recursion (2-31, 2-32) and in steady state from the discrete
  algebraic Riccati equation (2-33, 2-34), via :func:`scipy.linalg.solve_discrete_are`.
* The alpha-radius pole region (2-35 .. 2-37): the Riccati equation solved for ``A/alpha`` and
  ``C/alpha`` places every observer pole inside the circle of radius alpha.
* The disturbance models behind offset-free tracking: integrated white noise on chosen input
  channels and measured outputs (:func:`design_estimator`). The toolbox's rule (each unmeasured
  disturbance, then each measured output in turn while the model stays observable) can leave a
  model that is observable only in name: on the thesis motor it integrates the brush drop and an
  output disturbance on the speed; the brush drop moves the steady current by 0.0036 A per volt
  (through the damping alone), so a mismatch that shows in the current takes a filter pole at
  0.99994 (six minutes at 20 ms) to explain, and the speed keeps an offset meanwhile.
  The default instead takes as many integrators as there are measured outputs (the number
  offset-free tracking needs: Pannocchia & Rawlings 2003, Maeder, Borrelli & Morari 2009), from
  every input and measured output, and among the observable sets the one whose Kalman filter
  settles fastest.

Gains are in the *filter* ("current estimator") form the MPC Toolbox uses: with the innovation
``e = y(k) - C x(k|k-1)``, ``x(k|k) = x(k|k-1) + M e`` and ``x(k+1|k) = A x(k|k) + B u(k)``; the
predictor gain of (2-21) is ``K_ob = A M``.
"""

from __future__ import annotations

import copy
import itertools
import pickle
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import linalg, signal

from offroad_mpc.control.lti import structure
from offroad_mpc.core.errors import InputError


@dataclass(frozen=True)
class KalmanGain:
    """Steady-state (or final recursive) Kalman quantities.

    Attributes
    ----------
    predictor
        K_ob of (2-31)/(2-34): ``x(k+1|k) = A x(k|k-1) + B u + K_ob (y - C x(k|k-1))``.
    filter
        M: ``x(k|k) = x(k|k-1) + M (y - C x(k|k-1))``; ``K_ob = A M``.
    covariance
        P of (2-32)/(2-33), the a-priori error covariance.
    """

    predictor: np.ndarray
    filter: np.ndarray
    covariance: np.ndarray

    def observer_poles(self, A: np.ndarray, C: np.ndarray) -> np.ndarray:
        """Eigenvalues of ``A - K_ob C`` (2-22)."""
        return np.linalg.eigvals(A - self.predictor @ C)


def _check(A: np.ndarray, C: np.ndarray, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, ...]:
    A = np.atleast_2d(np.asarray(A, dtype=float))
    C = np.atleast_2d(np.asarray(C, dtype=float))
    n, q = A.shape[0], C.shape[0]
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    R = np.atleast_2d(np.asarray(R, dtype=float))
    if Q.shape != (n, n):
        raise InputError(f"process noise covariance must be {n}x{n}, got {Q.shape}")
    if R.shape != (q, q):
        raise InputError(f"measurement noise covariance must be {q}x{q}, got {R.shape}")
    if np.min(np.linalg.eigvalsh(0.5 * (R + R.T))) <= 0:
        raise InputError("measurement noise covariance must be positive definite")
    if np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T))) < -1e-12:
        raise InputError("process noise covariance must be positive semidefinite")
    return A, C, Q, R


def kalman_gain(A: np.ndarray, C: np.ndarray, Q: np.ndarray, R: np.ndarray) -> KalmanGain:
    """Steady-state Kalman gain from the DARE (2-33, 2-34).

    Raises
    ------
    InputError
        If ``(A, C)`` is not detectable (no stabilising solution exists).
    """
    A, C, Q, R = _check(A, C, Q, R)
    report = structure(A, np.zeros((A.shape[0], 0)), C)
    if not report.detectable:
        modes = ", ".join(f"{m:.4g}" for m in report.unobservable_modes)
        raise InputError(f"estimator: the model is not detectable from the measured outputs (unobservable modes {modes})")
    try:
        P = linalg.solve_discrete_are(A.T, C.T, Q, R)
    except (np.linalg.LinAlgError, ValueError) as error:
        raise InputError(f"estimator: the Riccati equation has no stabilising solution ({error})") from None
    innovation = C @ P @ C.T + R
    M = np.linalg.solve(innovation.T, (P @ C.T).T).T
    return KalmanGain(predictor=A @ M, filter=M, covariance=P)


def kalman_gain_recursive(
    A: np.ndarray, C: np.ndarray, Q: np.ndarray, R: np.ndarray, P0: np.ndarray | None = None, steps: int = 1000,
    tolerance: float = 1e-12,
) -> tuple[KalmanGain, int]:
    """Iterate (2-31, 2-32) from ``P0`` until P stops changing; return the gain and the steps taken."""
    A, C, Q, R = _check(A, C, Q, R)
    P = np.eye(A.shape[0]) if P0 is None else np.asarray(P0, dtype=float)
    for step in range(1, steps + 1):
        innovation = R + C @ P @ C.T
        gain = P @ C.T @ np.linalg.inv(innovation)
        P_next = A @ (P - gain @ C @ P) @ A.T + Q
        if np.max(np.abs(P_next - P)) <= tolerance * max(1.0, np.max(np.abs(P))):
            P = P_next
            break
        P = P_next
    innovation = R + C @ P @ C.T
    M = P @ C.T @ np.linalg.inv(innovation)
    return KalmanGain(predictor=A @ M, filter=M, covariance=P), step


def alpha_radius_gain(A: np.ndarray, C: np.ndarray, Q: np.ndarray, R: np.ndarray, alpha: float) -> KalmanGain:
    """Observer gain with every pole of ``A - K_ob C`` inside radius ``alpha`` (2-35 .. 2-37).

    The DARE is solved for ``A/alpha, C/alpha``; the resulting gain applied to ``(A, C)`` has
    eigenvalues ``alpha`` times those of the stable transformed error system.
    """
    if not (np.isfinite(alpha) and 0 < alpha < 1):
        raise InputError(f"alpha = {alpha!r} is invalid (allowed range (0, 1))")
    A = np.atleast_2d(np.asarray(A, dtype=float))
    C = np.atleast_2d(np.asarray(C, dtype=float))
    transformed = kalman_gain(A / alpha, C / alpha, Q, R)
    # (2-36): x_t(k+1) = (1/alpha)(A - K_hat C) x_t = (A_hat - K_hat C_hat) x_t, so the gain on the
    # original system is the transformed predictor gain as it stands
    K = transformed.predictor
    M = np.linalg.solve(A, K) if np.linalg.matrix_rank(A) == A.shape[0] else np.linalg.pinv(A) @ K
    return KalmanGain(predictor=K, filter=M, covariance=transformed.covariance)


def luenberger_gain(A: np.ndarray, C: np.ndarray, poles: np.ndarray) -> np.ndarray:
    """Observer gain K_ob placing the eigenvalues of ``A - K_ob C`` at ``poles`` (2-21, 2-22)."""
    A = np.atleast_2d(np.asarray(A, dtype=float))
    C = np.atleast_2d(np.asarray(C, dtype=float))
    report = structure(A, np.zeros((A.shape[0], 0)), C)
    if not report.observable:
        raise InputError("observer: (A, C) is not observable, the poles cannot be placed")
    placed = signal.place_poles(A.T, C.T, np.asarray(poles))
    return placed.gain_matrix.T


@dataclass(frozen=True)
class DisturbanceModel:
    """The plant augmented with integrated white-noise disturbance models.

    State ``[x_plant; integrators]``: one integrator per entry of ``channels``, an input channel
    (``("input", k)``: the integrator adds to input k of the plant model) or a measured output
    (``("output", j)``: it adds to output j). ``noise_input`` maps the white noise driving the
    augmented state: MV noise on the plant, one unit per integrator, then the unmeasured
    disturbances that are not integrated (white noise on the plant); ``noise_kinds`` says which
    variance each column takes (``"mv"`` or ``"disturbance"``).

    ``candidates`` lists every set that was considered, with the spectral radius of its Kalman
    filter (``None``: unobservable), and ``reason`` says why ``channels`` was chosen.
    """

    A: np.ndarray
    B_mv: np.ndarray
    B_md: np.ndarray
    C: np.ndarray
    D_md: np.ndarray
    measured: np.ndarray
    noise_input: np.ndarray
    plant_states: int
    channels: tuple[tuple[str, int], ...] = ()
    noise_kinds: tuple[str, ...] = ()
    labels: tuple[str, ...] = ()
    candidates: tuple[tuple[tuple[str, ...], float | None], ...] = field(default=(), repr=False)
    reason: str = ""

    @property
    def states(self) -> int:
        return self.A.shape[0]

    @property
    def C_measured(self) -> np.ndarray:
        return self.C[self.measured]

    @property
    def input_disturbances(self) -> int:
        """Number of integrators on input channels."""
        return sum(kind == "input" for kind, _ in self.channels)

    @property
    def output_disturbance_channels(self) -> tuple[int, ...]:
        """Measured outputs with an output-disturbance integrator."""
        return tuple(index for kind, index in self.channels if kind == "output")

    @property
    def integrators(self) -> int:
        return len(self.channels)


@dataclass(frozen=True)
class PlantModel:
    """The plant of an MPC model, all inputs in one matrix (MV, MD and UD columns named)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    manipulated: tuple[int, ...]
    measured_disturbances: tuple[int, ...]
    unmeasured_disturbances: tuple[int, ...]
    measured: tuple[int, ...]
    input_names: tuple[str, ...] = ()
    output_names: tuple[str, ...] = ()

    def input_name(self, k: int) -> str:
        return self.input_names[k] if k < len(self.input_names) else f"u{k + 1}"

    def output_name(self, j: int) -> str:
        return self.output_names[j] if j < len(self.output_names) else f"y{j + 1}"


def _augment(plant: PlantModel, channels: list[tuple[str, int]]) -> DisturbanceModel:
    """The plant with integrators on ``channels``; the unmeasured inputs left out are white noise."""
    n, ny = plant.A.shape[0], plant.C.shape[0]
    mv, md = list(plant.manipulated), list(plant.measured_disturbances)
    k = len(channels)
    total = n + k
    A = np.zeros((total, total))
    A[:n, :n] = plant.A
    A[n:, n:] = np.eye(k)
    C = np.zeros((ny, total))
    C[:, :n] = plant.C
    for column, (kind, index) in enumerate(channels):
        if kind == "input":
            A[:n, n + column] = plant.B[:, index]
            C[:, n + column] = plant.D[:, index]
        else:
            C[index, n + column] = 1.0
    B_mv = np.zeros((total, len(mv)))
    B_mv[:n] = plant.B[:, mv]
    B_md = np.zeros((total, len(md)))
    B_md[:n] = plant.B[:, md]
    white = [u for u in plant.unmeasured_disturbances if ("input", u) not in channels]
    noise = np.zeros((total, len(mv) + k + len(white)))
    noise[:n, : len(mv)] = plant.B[:, mv]
    noise[n:, len(mv): len(mv) + k] = np.eye(k)
    for column, u in enumerate(white, start=len(mv) + k):
        noise[:n, column] = plant.B[:, u]
    kinds = ("mv",) * len(mv) + ("disturbance",) * (k + len(white))
    roles = {u: "unmeasured disturbance" for u in plant.unmeasured_disturbances}
    roles.update({u: "measured disturbance" for u in md})
    roles.update({u: "manipulated variable" for u in mv})
    labels = tuple(
        f"input {plant.input_name(index)} ({roles[index]})" if kind == "input" else f"output {plant.output_name(index)}"
        for kind, index in channels
    )
    return DisturbanceModel(A=A, B_mv=B_mv, B_md=B_md, C=C, D_md=plant.D[:, md].astype(float),
                            measured=np.asarray(plant.measured, dtype=int), noise_input=noise, plant_states=n,
                            channels=tuple(channels), noise_kinds=kinds, labels=labels)


def noise_covariances(model: DisturbanceModel, mv_variance: np.ndarray, disturbance_variance: float,
                      measurement_variance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Process and measurement covariances of a disturbance model (variances per MV and per
    measured output, in engineering units squared)."""
    variances = np.array([mv_variance[i] if kind == "mv" else disturbance_variance
                          for i, kind in enumerate(model.noise_kinds)], dtype=float)
    G = model.noise_input
    return G @ np.diag(variances) @ G.T, np.diag(np.asarray(measurement_variance, dtype=float))


def _filter_radius(model: DisturbanceModel, covariances: tuple[np.ndarray, np.ndarray]) -> tuple[float | None, KalmanGain | None]:
    """Spectral radius of the steady-state Kalman filter, or None if the model is not detectable.

    Detectable (every unobservable mode stable) is what the filter needs; a model may carry a
    stable unobservable state, such as MPC-I's memory of its last move
    (:func:`offroad_mpc.control.motor_models.with_input_memory`), which no prediction reads."""
    C = model.C_measured
    if not structure(model.A, np.zeros((model.states, 0)), C).detectable:
        return None, None
    try:
        gain = kalman_gain(model.A, C, *covariances)
    except InputError:
        return None, None
    return float(np.max(np.abs(gain.observer_poles(model.A, C)))), gain


_DESIGNS: dict[bytes, tuple[DisturbanceModel, KalmanGain]] = {}
DESIGNS_KEPT = 16
"""Estimator designs kept per process (a study builds the same controller for every run: the
automatic disturbance model compares about ten Kalman designs, most of a controller's set-up)."""


def design_estimator(plant: PlantModel, output_disturbance: str | list[int], mv_variance: np.ndarray,
                     disturbance_variance: float, measurement_variance: np.ndarray) -> tuple[DisturbanceModel, KalmanGain]:
    """The disturbance model and its steady-state Kalman gain (:func:`estimator_design`), a copy of
    the design kept from an earlier call with the same arguments (exactly: their pickled bytes)."""
    key = pickle.dumps((plant, output_disturbance, np.asarray(mv_variance, dtype=float), float(disturbance_variance),
                        np.asarray(measurement_variance, dtype=float)))
    design = _DESIGNS.get(key)
    if design is None:
        design = estimator_design(plant, output_disturbance, mv_variance, disturbance_variance, measurement_variance)
        if len(_DESIGNS) >= DESIGNS_KEPT:
            del _DESIGNS[next(iter(_DESIGNS))]  # the oldest
        _DESIGNS[key] = design
    return copy.deepcopy(design)


def estimator_design(plant: PlantModel, output_disturbance: str | list[int], mv_variance: np.ndarray,
                     disturbance_variance: float, measurement_variance: np.ndarray) -> tuple[DisturbanceModel, KalmanGain]:
    """The disturbance model and its steady-state Kalman gain.

    ``output_disturbance``:

    * ``"auto"`` (default): integrators on as many channels as there are measured outputs, from
      the inputs (unmeasured disturbances, MVs, measured disturbances) and the measured outputs,
      the observable set whose filter has the smallest spectral radius (it removes an offset
      fastest); ties go to the toolbox's order (unmeasured disturbances, outputs, MVs, measured
      disturbances). If no set that large is observable, the largest observable size is used.
      Unmeasured disturbances left out are white noise.
    * ``"toolbox"``: the MPC Toolbox's rule: each unmeasured disturbance, then each measured
      output in turn while the model stays observable.
    * ``"none"``: the unmeasured disturbances only.
    * a list of measured-output indices: the unmeasured disturbances and those outputs.
    """
    measured = list(plant.measured)

    def covariances(model: DisturbanceModel) -> tuple[np.ndarray, np.ndarray]:
        return noise_covariances(model, mv_variance, disturbance_variance, measurement_variance)

    uds = [("input", u) for u in plant.unmeasured_disturbances]
    if isinstance(output_disturbance, str) and output_disturbance == "auto":
        pool = uds + [("output", j) for j in measured] + [("input", u) for u in plant.manipulated] + [
            ("input", u) for u in plant.measured_disturbances]
        candidates: list[tuple[tuple[str, ...], float | None]] = []
        best: tuple[float, DisturbanceModel, KalmanGain] | None = None
        for size in range(min(len(measured), len(pool)), 0, -1):
            sets = list(itertools.combinations(pool, size))
            if len(sets) > 500:
                raise InputError(f"output_disturbance = 'auto' would compare {len(sets)} disturbance models; "
                                 "give the measured-output list or 'toolbox'")
            for channels in sets:
                model = _augment(plant, list(channels))
                radius, gain = _filter_radius(model, covariances(model))
                candidates.append((model.labels, radius))
                if radius is not None and (best is None or radius < best[0] - 1e-9):
                    best = (radius, model, gain)
            if best is not None:
                break
        if best is None:
            model = _augment(plant, [])
            radius, gain = _filter_radius(model, covariances(model))
            if gain is None:
                raise InputError("estimator: the plant is not detectable from the measured outputs, even without "
                                 "disturbance models")
            reason = "no integrator keeps the model observable: no disturbance model, tracking is not offset-free"
            best = (radius, model, gain)
        else:
            radius, model, _ = best
            size = model.integrators
            reason = (f"{size} integrator(s) for {len(measured)} measured output(s), the observable set of that size "
                      f"whose Kalman filter settles fastest (spectral radius {radius:.4g})")
        radius, model, gain = best
        return _with_report(model, tuple(candidates), reason), gain
    if isinstance(output_disturbance, str) and output_disturbance == "toolbox":
        channels = list(uds)
        for output in measured:
            trial = _augment(plant, channels + [("output", output)])
            if structure(trial.A, np.zeros((trial.states, 0)), trial.C_measured).observable:
                channels.append(("output", output))
        reason = "the MPC Toolbox rule: each unmeasured disturbance, then each measured output while observable"
    elif isinstance(output_disturbance, str) and output_disturbance == "none":
        channels = list(uds)
        reason = "output_disturbance='none': the unmeasured disturbances only"
    elif isinstance(output_disturbance, str):
        raise InputError(f"output_disturbance = {output_disturbance!r} is invalid (allowed: 'auto', 'toolbox', 'none' "
                         "or a list of measured-output indices)")
    else:
        outputs = [int(c) for c in output_disturbance]
        for c in outputs:
            if c not in measured:
                raise InputError(f"output_disturbance: output {c} is not measured (allowed: {measured})")
        channels = uds + [("output", c) for c in outputs]
        reason = f"output_disturbance={outputs}: the unmeasured disturbances and those outputs"
    model = _augment(plant, channels)
    radius, gain = _filter_radius(model, covariances(model))
    if gain is None:
        modes = ", ".join(f"{m:.4g}" for m in structure(model.A, np.zeros((model.states, 0)), model.C_measured).unobservable_modes)
        raise InputError(f"the estimator model (plant + disturbance models) is not detectable from the measured outputs: "
                         f"unobservable modes {modes}")
    return _with_report(model, ((model.labels, radius),), reason), gain


def _with_report(model: DisturbanceModel, candidates, reason: str) -> DisturbanceModel:
    return replace(model, candidates=candidates, reason=reason)


def augment_with_disturbances(
    A: np.ndarray,
    B_mv: np.ndarray,
    B_md: np.ndarray,
    B_ud: np.ndarray,
    C: np.ndarray,
    D_md: np.ndarray,
    D_ud: np.ndarray,
    measured: np.ndarray,
    output_disturbance: str | list[int] = "toolbox",
) -> DisturbanceModel:
    """The plant with the toolbox's integrators (no Kalman design; see :func:`design_estimator`).

    ``output_disturbance``: ``"toolbox"`` adds an integrator on each unmeasured disturbance and on
    each measured output in turn while the augmented model stays observable; ``"none"`` the
    unmeasured disturbances only; a list gives the measured-output indices.
    """
    nu, nv, nd = B_mv.shape[1], B_md.shape[1], B_ud.shape[1]
    plant = PlantModel(
        A=np.asarray(A, dtype=float), B=np.hstack([B_mv, B_md, B_ud]).astype(float), C=np.asarray(C, dtype=float),
        D=np.hstack([np.zeros((C.shape[0], nu)), D_md, D_ud]).astype(float), manipulated=tuple(range(nu)),
        measured_disturbances=tuple(range(nu, nu + nv)), unmeasured_disturbances=tuple(range(nu + nv, nu + nv + nd)),
        measured=tuple(int(j) for j in measured),
    )
    uds = [("input", u) for u in plant.unmeasured_disturbances]
    if output_disturbance == "none":
        return _augment(plant, uds)
    if isinstance(output_disturbance, str):
        if output_disturbance != "toolbox":
            raise InputError(f"output_disturbance = {output_disturbance!r} is invalid here (allowed: 'toolbox', 'none' or a list)")
        channels = list(uds)
        for output in plant.measured:
            trial = _augment(plant, channels + [("output", output)])
            if structure(trial.A, np.zeros((trial.states, 0)), trial.C_measured).observable:
                channels.append(("output", output))
        return _augment(plant, channels)
    for c in output_disturbance:
        if c not in plant.measured:
            raise InputError(f"output disturbance on output {c}: only measured outputs can carry one")
    return _augment(plant, uds + [("output", int(c)) for c in output_disturbance])
