"""The compiled loop: one sample written once, and the one loop over a window.

One sample of the loop, every ``sampling_period`` (Ts), in this order:

1. :func:`sample_start`, everything before the controller: the tracking errors of the
   instant are added to the run's sums (:func:`mwip.sim.metrics.accumulate_instant`),
   the sensors read the plant
   (the tilt sensor with noise and quantised encoders differenced over Ts, or the IMU
   and the firmware's estimators) and write the measurement ``y``;
2. the controller computes a torque from ``y`` (its reset at the run's first sample);
3. :func:`sample_end`, everything after the controller: the torque is clipped to the
   actuator limit per wheel (:func:`clip_torque`), held over the period after the
   actuation delay and the plant integrated by RK4 at a substep that divides Ts, with
   the external torques at the RK4 stage times (a torque source, or the firmware's
   torque-to-duty conversion and DC motors, :func:`drive_period`; with sampling jitter
   over the pieces of the jittered period); the applied torque and the state are
   carried, added to the run's metric sums (:func:`mwip.sim.metrics.accumulate_sample`),
   and the sample ends as completed, fallen (``|theta| > fall_angle``) or
   diverged (non-finite state) (:func:`status_of`);
4. the controller is told the applied torque.

Every loop runs its samples through these two halves, so a change to the order of a
sample is a change here and nowhere else: :func:`run_loop` (the built-in compiled
controllers in :func:`mwip.simulate`, a user's numba controller, the batch kernel of
:mod:`mwip.sim.batch`), the loop for controllers written in Python
(:mod:`mwip.sim.loop`, which calls the two compiled halves around the Python
controller) and the environments' step (:mod:`mwip.envs._kernel`: the end of one
sample, then the start of the next for the observation).

How the controller is plugged in. :func:`run_loop` takes the controller's per-sample
pieces as arguments: ``params`` and, for a user's numba controller
(:class:`mwip.control.numba_controller.NumbaController`), its ``step`` and ``reset``
functions (numba specialises the loop on the functions passed). For the built-in
controllers ``step`` and ``reset`` are ``None`` and ``params`` is the configuration
array of :mod:`mwip.control._kernels`; numba resolves ``step is None`` while it
compiles (it prunes the branch not taken), so each kind's loop contains its own
controller code and nothing else. This is chosen over a generator (a factory that
builds one loop per controller) because of the on-disk cache: the built-in loop is the
one every run and study uses and its first compilation takes tens of seconds, and numba
caches a function on disk only when its signature names types alone. A function passed
as an argument, or captured by a factory's closure, makes the signature (or the cache
key) name a function object that is new in every process, so those loops compile again
in every process, which is acceptable for a user's controller (it always was) and not
for the built-in one. With ``step=None`` the signature is types only, and the built-in
loop is cached as before.

Variants, by the same pruning. A run compiles only what it uses: :func:`run_loop` and the
two halves take trailing flags (``tracking``, ``imu``, ``motors``, ``jitter``) that are
None where the run does not use the command-tracking controllers, the IMU and the
firmware's estimators, the DC motors or sampling jitter, and numba prunes the branches
on ``flag is None`` while it compiles; :func:`variant` picks the flags of a run. Each
variant is one more cached signature of the same functions, so the sample order stays
written once. The defaults (True) compile everything and let ``L`` decide at run time
(the Python loop, the environments and the batch call the halves that way). The paper's
run thus compiles and runs the tilt sensor, its controller and the RK4 period only: the
first run on an empty cache compiles a third of the code, and the loop runs as fast as
one written for that run alone (``benchmarks/bench_loop.py``). The two halves are
inlined where a compiled loop calls them (numba's ``inline="always"``, which keeps the
pruning): a call would copy the whole of ``L`` twice per sample. Inlining still binds
``L`` to each half, and numba counts the references to each of its arrays at every
binding (atomic operations), so :func:`run_loop` first takes its arrays as views that are
not counted (:func:`borrowed`); with them the pieces cost what the same operations
written out in one loop body cost.

Arrays are read and written through the named slots of :mod:`mwip.sim.slots`:
``carry`` (``K_*``), ``LoopInputs.act`` (``A_*``), ``.sense`` (``Z_*``), ``.aux``
(``X_*``), raw readings (``RAW_*``), status codes (``CODE_*``); the plant's arrays
through those of :mod:`mwip.plant._kernels`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from mwip.control import _kernels as ctrl
from mwip.plant._kernels import (
    I_B,
    I_FWD,
    I_GBX,
    I_IMAX,
    I_IND,
    I_LAT,
    I_NG,
    I_R,
    I_RES,
    I_TC,
    I_UP,
    I_WC,
    body_rates,
    complementary_step,
    deriv8,
    difference_step,
    drive,
    imu_sample,
    lowpass_step,
    observer_step,
    quantise,
    rk4_step,
    shaft_speeds,
    slope_terms,
    specific_force_at,
    tilt_kalman_step,
    torque_to_duty,
)
from mwip.sim.inputs import LoopInputs
from mwip.sim.metrics import accumulate_instant, accumulate_sample, accumulate_start
from mwip.sim.scenario import AT_LIMIT, delay_split
from mwip.sim.slots import (
    A_MODE,
    A_NOM,
    A_SIZE,
    A_TRUE,
    CODE_COMPLETED,
    CODE_DIVERGED,
    CODE_FELL,
    K_BIAS,
    K_DL,
    K_DR,
    K_E,
    K_IL,
    K_IR,
    K_OBS_L,
    K_OBS_R,
    K_PENDING,
    K_PREV_L,
    K_PREV_R,
    K_RATE_L,
    K_RATE_R,
    K_S,
    K_SIZE,
    K_TILT,
    K_UL,
    K_UR,
    RAW_ACCEL_X,
    RAW_ACCEL_Z,
    RAW_COUNT_L,
    RAW_COUNT_R,
    RAW_GYRO,
    X_ACCEL_X,
    X_ACCEL_Y,
    X_ACCEL_Z,
    X_AT_CURRENT_LIMIT,
    X_AT_VOLTAGE_LIMIT,
    X_BUS_VOLTAGE,
    X_CURRENT_L,
    X_CURRENT_R,
    X_DUTY_L,
    X_DUTY_R,
    X_ENERGY_ELECTRICAL,
    X_GYRO_BIAS_ESTIMATE,
    X_GYRO_PITCH,
    X_TILT_ESTIMATE,
    X_WHEEL_TORQUE_L,
    X_WHEEL_TORQUE_R,
    Z_COMP_A,
    Z_KB0,
    Z_KQA,
    Z_KQB,
    Z_KR,
    Z_LP_A,
    Z_MODE,
    Z_OBS_Q,
    Z_OBS_V0,
    Z_SPEED,
    Z_TILT,
)

# --------------------------------------------------------------------------------------
# The sample, written once


@njit(cache=True, inline="always")
def sample_start(L, c, s, j, y, imu=True, motors=True):
    """Run everything before the controller in sample ``j`` of the window of ``L``.

    The sensors read state ``s`` and write the measurement ``y``, updating the carried
    sensor and estimator states in ``c``.

    The tilt sensor with noise (``sense[Z_MODE] == 0``) is :func:`measure`; with an IMU
    the accelerometer sees the specific force under the torques acting at t_k, the gyro
    the body rates, both with errors, and the chosen estimators make the tilt and the
    wheel rates (:func:`estimate`; docs/asbuilt.md, "One sample").

    ``imu`` and ``motors`` are the variant flags of :func:`variant` (None: compiled
    without the IMU and estimators, or without the motors; the default keeps both and
    lets ``L`` decide).
    """
    accumulate_instant(L, c, s, j)
    Z = L.sense
    if imu is None or Z[Z_MODE] == 0.0:
        c[K_PREV_R], c[K_PREV_L] = measure(
            L.P, L.slope, s, L.enc_res, L.Ts, L.noise[j, 0], L.noise[j, 1], c[K_PREV_R],
            c[K_PREV_L], y,
        )  # fmt: skip
        half_track = L.P[I_R] / (2.0 * L.P[I_B])
        mean = y[2] - y[1]
        diff = y[4] / half_track
        c[K_RATE_R] = mean + 0.5 * diff
        c[K_RATE_L] = mean - 0.5 * diff
        return
    P = L.P
    Ip = L.imu
    first = L.first_step + j == 0
    # Wheel torques acting at t_k (before the new command): the period's first input.
    periods = split_delay(L.n_delay, L.n_sub)[0]
    if motors is not None and L.act[A_MODE] != 0.0:
        held_r, held_l = held(c, periods + 1, K_DR, K_DL)
        out = _motor_at(L, c, s, held_r, held_l)
        u_r, u_l = out[0], out[1]
    else:
        u_r, u_l = held(c, periods + 1, K_UR, K_UL)
    d = L.D[j * _rows_per_sample(L)]
    f = specific_force_at(P, L.slope, s, u_r, u_l, d[0], d[1], d[2], Ip[I_FWD], Ip[I_LAT],
                          Ip[I_UP])  # fmt: skip
    w = body_rates(L.slope, s)
    n = L.imu_noise[j]
    bias = (c[K_BIAS], c[K_BIAS + 1], c[K_BIAS + 2])
    acc, gyro, nxt = imu_sample(Ip, L.Ts, f, w, bias, n)
    c[K_BIAS], c[K_BIAS + 1], c[K_BIAS + 2] = nxt
    g = gyro[1]
    phi_r, phi_l = encoder_angles(P, s)
    res = L.enc_res
    tilt_sensor = s[1] + L.noise[j, 0] if Z[Z_TILT] == 0.0 else 0.0
    th, b_est = estimate(L, c, g, acc[0], acc[2], quantise(phi_r, res),
                         quantise(phi_l, res), first, tilt_sensor, y)  # fmt: skip
    if L.aux.shape[0] > 0:
        L.aux[j, X_TILT_ESTIMATE] = th
        L.aux[j, X_GYRO_BIAS_ESTIMATE] = b_est
        L.aux[j, X_ACCEL_X] = acc[0]
        L.aux[j, X_ACCEL_Y] = acc[1]
        L.aux[j, X_ACCEL_Z] = acc[2]
        L.aux[j, X_GYRO_PITCH] = g


@njit(cache=True, inline="always")
def sample_end(L, c, s, j, ur, ul, duty, motors=True, jitter=True):
    """Run everything after the controller in sample ``j``.

    Clip the commanded wheel torques ``ur``, ``ul`` (N m) to the limit, move the plant over
    the period, carry the applied torque and the new state in ``c``, and say how the sample
    ended.

    Torque mode (``act[A_MODE] == 0``): the torque held after the actuation delay,
    :func:`advance` over the substeps. Voltage mode: the firmware's conversion (nominal
    motor, estimated wheel rates) gives the duties, held after the delay, and the true
    motors drive the wheels in every RK4 stage (:func:`drive_period`). With sampling
    jitter the period runs from t_k to t_k+1 in the pieces of ``L.pieces[j]`` (the
    substep grid cut at t_k, at the switching instant t_k + delay and at t_k+1), the
    previous input before the switch.

    ``duty`` is None, or the PWM duties ``(d_r, d_l)`` that a ``raw_io`` controller
    (firmware with its own actuation) computed for the motors; the torques are then
    only recorded. Returns ``(state, ur, ul, status)``: the state at the period's end,
    the applied torques and a status code (:func:`status_of`). ``motors`` and ``jitter``
    are the variant flags of :func:`variant` (None: compiled without the motors, or
    without sampling jitter; the default keeps both and lets ``L`` decide).
    """
    ur, ul = clip_torque(L.torque_limit, ur, ul)
    if duty is not None:
        s = drive_period(L, c, s, duty[0], duty[1], j)
    elif motors is not None and L.act[A_MODE] != 0.0:
        Mn = L.act[A_NOM:A_SIZE]
        N = L.P[I_NG]
        d_r = torque_to_duty(Mn, N, ur, c[K_RATE_R])
        d_l = torque_to_duty(Mn, N, ul, c[K_RATE_L])
        s = drive_period(L, c, s, d_r, d_l, j)
    else:
        periods, rest = split_delay(L.n_delay, L.n_sub)
        a_r, a_l = held(c, periods + 1, K_UR, K_UL)
        b_r, b_l = (ur, ul) if periods == 0 else held(c, periods, K_UR, K_UL)
        if jitter is None or L.jitter.shape[0] == 0:
            s = advance(L.P, L.slope, s, a_r, a_l, b_r, b_l, rest, L.D, j * L.n_sub,
                        L.n_sub, L.h)  # fmt: skip
        else:
            n_pieces = _rows_per_sample(L)
            i0 = j * n_pieces
            switch = L.switch[j]
            for m in range(n_pieces):
                h = L.pieces[j, m]
                if h > 0.0:
                    d = L.D[i0 + m]
                    a, b = (a_r, a_l) if m < switch else (b_r, b_l)
                    s = rk4_step(L.P, L.slope, s, a, b, (d[0], d[1], d[2]), (d[3], d[4], d[5]),
                                 (d[6], d[7], d[8]), h)  # fmt: skip
        push(c, periods, K_UR, K_UL)
    return sample_finish(L, c, s, ur, ul)


@njit(cache=True, inline="always")
def carried_state(c):
    """Return the 8-state carried in ``c`` (its ``K_S`` slots), a tuple."""
    return (c[K_S], c[K_S + 1], c[K_S + 2], c[K_S + 3], c[K_S + 4], c[K_S + 5], c[K_S + 6],
            c[K_S + 7])  # fmt: skip


@njit(cache=True, inline="always")
def sample_finish(L, c, s, ur, ul):
    """End a sample whose period has run: the last part of :func:`sample_end`.

    Carry the applied torques ``ur``, ``ul`` (N m) and the period's final state ``s`` in
    ``c``, add them to the metric sums, and return ``(s, ur, ul, status)``. A runner that
    integrates the period elsewhere (the environments' lanes, :mod:`mwip.envs._kernel`)
    ends the sample with this, after :func:`clip_torque`.
    """
    c[K_UR] = ur
    c[K_UL] = ul
    for i in range(8):
        c[K_S + i] = s[i]
    accumulate_sample(c, s, ur, ul, L.torque_limit)
    return s, ur, ul, status_of(L, s)


@njit(cache=True, inline="always")
def clip_torque(limit, ur, ul):
    """Clip the wheel torques (N m) to the actuator limit per wheel."""
    return min(max(ur, -limit), limit), min(max(ul, -limit), limit)


@njit(cache=True, inline="always")
def status_of(L, s):
    """Say how a sample that ends at state ``s`` ended.

    ``CODE_DIVERGED`` when the state is not finite, ``CODE_FELL`` when ``|theta|`` passed
    the fall angle, else ``CODE_COMPLETED``.
    """
    if not finite(s):
        return CODE_DIVERGED
    if abs(s[1]) > L.fall_angle:
        return CODE_FELL
    return CODE_COMPLETED


@njit(cache=True, inline="always")
def finite(s):
    """Whether every entry of the state ``s`` is finite."""
    for v in s:
        if not math.isfinite(v):
            return False
    return True


# --------------------------------------------------------------------------------------
# The loop


def _run_loop(L, params, step, reset, carry, mem, states, ys, us, sigs, tracking=True,
              imu=True, motors=True, jitter=True):  # fmt: skip
    """Run the loop over the window of ``L``; return (samples done, status code).

    The controller: ``step`` and ``reset`` None, ``params`` the configuration array of a
    built-in controller (:mod:`mwip.control._kernels`: ``ctrl_step``, ``ctrl_reset``,
    ``ctrl_applied``); or a user's numba functions ``step(params, mem, y, mem_next) ->
    (u_r, u_l)`` and ``reset(params, y0, mem)`` with its ``params`` (module docstring).

    ``carry`` (``K_*`` slots) and the controller memory ``mem`` are read at the start
    and hold the loop's state at the end, so the next window continues the run exactly.
    ``states[0]`` is the state at the window's start, ``states[j + 1]`` after its sample
    ``j``; ``ys``, ``us`` and ``sigs`` (the built-in controllers' internal signals) get
    one row per sample.

    ``tracking``, ``imu``, ``motors``, ``jitter``: the variant of the loop
    (:func:`variant`); the defaults compile everything and let ``L`` and ``params``
    decide at run time.
    """
    # Uncounted views for the samples (:func:`borrowed`): each inlined piece binds ``L``,
    # which would otherwise count references to its 13 arrays twice per binding.
    L, params, c = borrowed(L), borrowed(params), borrowed(carry)
    mem, states, ys, us, sigs = borrowed((mem, states, ys, us, sigs))
    s = carried_state(c)
    for i in range(8):
        states[0, i] = s[i]
    n_mem = mem.shape[0]
    mem_next = np.empty(n_mem)
    for j in range(L.n_steps):
        y = ys[j]
        sample_start(L, c, s, j, y, imu, motors)
        if step is None:
            if L.first_step + j == 0:
                ctrl.ctrl_reset(params, y, mem, tracking)
            if tracking is None:
                v_d = 0.0
                omega_d = 0.0
            else:
                v_d = L.command[j, 0]
                omega_d = L.command[j, 1]
            ur, ul = ctrl.ctrl_step(params, mem, y, mem_next, sigs[j], v_d, omega_d, tracking)
        else:
            if L.first_step + j == 0:
                reset(params, y, mem)
            ur, ul = step(params, mem, y, mem_next)
        s, ur, ul, status = sample_end(L, c, s, j, ur, ul, None, motors, jitter)
        if step is None:
            ctrl.ctrl_applied(mem_next, ur, ul)
        for i in range(n_mem):  # an element loop: a slice copy compiles shape checks
            mem[i] = mem_next[i]
        us[j, 0] = ur
        us[j, 1] = ul
        for i in range(8):
            states[j + 1, i] = s[i]
        if status != CODE_COMPLETED:
            return j + 1, status
    return L.n_steps, CODE_COMPLETED


def variant(L, params=None):
    """Return the variant flags of the loop for the window ``L`` and configuration ``params``.

    A tuple ``(tracking, imu, motors, jitter)`` for :func:`run_loop` (and the flags of
    :func:`sample_start` and :func:`sample_end`), each None where the run does not use
    the feature, so that numba compiles the loop without its code (it prunes a branch on
    ``flag is None`` while compiling), or True where ``L`` uses it: ``tracking`` the
    command-tracking controllers and the command (``params`` of a tracking kind, or None
    for a user's controller, whose loop does not read the command), ``imu`` the IMU and
    the firmware's estimators, ``motors`` the DC motors, ``jitter`` sampling jitter. A
    run with none of them pays for none of them, and compiles the least.
    """
    tracking = params is not None and params[ctrl.C_KIND] in ctrl.TRACKING_KINDS
    return (
        True if tracking else None,
        True if L.sense[Z_MODE] != 0.0 else None,
        True if L.act[A_MODE] != 0.0 else None,
        True if L.jitter.shape[0] > 0 else None,
    )


@intrinsic
def borrowed(typingctx, value):
    """Return ``value`` with its arrays as views that numba does not reference-count.

    numba counts the references to an array each time a variable is bound to it: an
    atomic increment, and a call with an atomic decrement when the variable dies. The
    loop binds ``L`` (13 arrays) to every piece it inlines, so a sample paid some sixty
    atomic operations and the calls around them, a fifth of the time of the paper's run
    (``benchmarks/bench_loop.py``). A borrowed view is the same array with no owner (its
    meminfo and parent are null, so the counting is a test of null): ``value`` may be an
    array, a tuple (a :class:`~mwip.sim.inputs.LoopInputs`) whose arrays are borrowed in
    turn, or anything else, returned as it is.

    A borrowed view must not outlive the arrays it views: it lives in the function that
    borrowed them, while the caller holds the arrays for the call, and is never
    returned, stored in something that outlives the call, or handed to Python.
    """

    def codegen(context, builder, signature, args):
        return _borrow(context, builder, value, args[0])

    return value(value), codegen


def _borrow(context, builder, ty, val):
    """Lower :func:`borrowed` for a value ``val`` of numba type ``ty``."""
    if isinstance(ty, types.Array):
        a = context.make_array(ty)(context, builder, value=val)
        a.meminfo = cgutils.get_null_value(a.meminfo.type)
        a.parent = cgutils.get_null_value(a.parent.type)
        return a._getvalue()
    if isinstance(ty, types.BaseTuple):
        for i, item_type in enumerate(ty.types):
            item = _borrow(context, builder, item_type, builder.extract_value(val, i))
            val = builder.insert_value(val, item, i)
        return val
    if context.enable_nrt:  # the result is a new reference: count it
        context.nrt.incref(builder, ty, val)
    return val


#: The loop for the built-in controllers (``step=None``), cached on disk.
run_loop = njit(cache=True, nogil=True)(_run_loop)
#: The same loop for a user's numba ``step`` and ``reset``: compiled in every process and
#: not cached, since a function argument makes the cache key new in every process (its
#: entries would pile up on disk unread).
run_loop_numba = njit(nogil=True)(_run_loop)


# --------------------------------------------------------------------------------------
# Starting a run


@njit(cache=True)
def loop_start(L, carry):
    """Set the carried state before the first sample: initial state, encoders, no torque."""
    s0 = L.s0
    s = (s0[0], s0[1], s0[2], s0[3], s0[4], s0[5], s0[6], s0[7])
    for i in range(8):
        carry[K_S + i] = s[i]
    carry[K_PREV_R], carry[K_PREV_L] = initial_encoders(L.P, s, L.enc_res, L.Ts)
    carry[K_UR] = 0.0
    carry[K_UL] = 0.0
    for i in range(K_IR, K_SIZE):
        carry[i] = 0.0
    for i in range(3):
        carry[K_BIAS + i] = L.imu[I_GBX + i]
    accumulate_start(carry, s)


@njit(cache=True)
def with_run(L, R, i):
    """``L`` with run ``i`` of the batch ``R`` (:class:`mwip.sim.inputs.BatchRuns`)."""
    jittered = R.jitter.shape[1] > 0
    D = R.D[i] if jittered else R.D[0]
    jitter = R.jitter[i] if jittered else L.jitter
    pieces = R.pieces[i] if jittered else L.pieces
    switch = R.switch[i] if jittered else L.switch
    imu_noise = R.imu_noise[i] if R.imu_noise.shape[1] > 0 else L.imu_noise
    return LoopInputs(
        R.P[i], R.slope[i], L.s0, L.first_step, L.n_steps, L.n_sub, L.h, L.Ts, D, R.noise[i],
        L.enc_res, L.torque_limit, L.fall_angle, L.n_delay, L.act, L.sense, L.imu, imu_noise,
        L.aux, L.command, jitter, pieces, switch,
    )  # fmt: skip


# --------------------------------------------------------------------------------------
# Sensing: the sensors, the IMU and the firmware's estimators


@njit(cache=True, inline="always")
def encoder_angles(P, s):
    """Return the motor angles ``psi_i - theta`` (rad) the encoders count, right and left."""
    k_ = P[I_B] / P[I_R]
    return s[0] + k_ * s[2] - s[1], s[0] - k_ * s[2] - s[1]


@njit(cache=True, inline="always")
def measure(P, slope, s, res, Ts, noise_tilt, noise_gyro, prev_r, prev_l, y):
    """Write the measurement of state ``s`` into ``y``; return the encoder readings."""
    _, d1, _ = slope_terms(slope, s[2])
    gyro = s[4] + d1 * s[5] + noise_gyro  # body pitch rate about the axle
    y[0] = s[1] + noise_tilt
    y[1] = gyro
    phi_r, phi_l = encoder_angles(P, s)
    half_track = P[I_R] / (2.0 * P[I_B])
    if res > 0.0:
        enc_r = math.floor(phi_r / res) * res
        enc_l = math.floor(phi_l / res) * res
        rate_r = (enc_r - prev_r) / Ts
        rate_l = (enc_l - prev_l) / Ts
    else:
        enc_r = phi_r
        enc_l = phi_l
        k_ = P[I_B] / P[I_R]
        psin_dot = s[3] + d1 * s[5]
        phi_dot = s[4] + d1 * s[5]
        rate_r = psin_dot + k_ * s[5] - phi_dot
        rate_l = psin_dot - k_ * s[5] - phi_dot
    y[2] = 0.5 * (rate_r + rate_l) + gyro
    y[3] = half_track * (enc_r - enc_l)
    y[4] = half_track * (rate_r - rate_l)
    return enc_r, enc_l


@njit(cache=True, inline="always")
def initial_encoders(P, s, res, Ts):
    """Extrapolate the encoder readings one period before t = 0 with the initial rates."""
    phi_r, phi_l = encoder_angles(P, s)
    k_ = P[I_B] / P[I_R]
    rate_r = s[3] + k_ * s[5] - s[4]
    rate_l = s[3] - k_ * s[5] - s[4]
    pr = phi_r - rate_r * Ts
    pl = phi_l - rate_l * Ts
    if res > 0.0:
        return math.floor(pr / res) * res, math.floor(pl / res) * res
    return pr, pl


@njit(cache=True)
def estimate(L, c, g, f_x, f_z, enc_r, enc_l, first, tilt_sensor, y):
    """Run the firmware's estimation on one sample of raw readings.

    Returns the tilt and gyro bias estimates and writes the measurement ``y``.

    ``g`` the pitch gyro (rad/s), ``f_x``, ``f_z`` the accelerometer's forward and axial
    components (m/s^2), ``enc_r``, ``enc_l`` the encoder readings (rad: whole counts
    times ``L.enc_res``), ``first`` whether this is the run's first sample;
    ``tilt_sensor`` is today's tilt sensor reading, used by the ``"noise"`` kind only.
    Updates the estimator states in ``c``. The generated C module of
    :mod:`mwip.codegen.io` computes exactly this, in the same order.
    """
    Z = L.sense
    kind = Z[Z_TILT]
    b_est = 0.0
    if kind == 0.0:
        th = tilt_sensor
    elif kind == 1.0:
        if first:
            th = math.atan2(-f_x, f_z)
        else:
            th = complementary_step(Z[Z_COMP_A], L.Ts, c[K_TILT], g, f_x, f_z)
        c[K_TILT] = th
    else:
        if first:
            x = (math.atan2(-f_x, f_z), 0.0, Z[Z_KR], 0.0, Z[Z_KB0])
        else:
            x = (c[K_TILT], c[K_TILT + 1], c[K_TILT + 2], c[K_TILT + 3], c[K_TILT + 4])
            x = tilt_kalman_step(L.Ts, Z[Z_KQA], Z[Z_KQB], Z[Z_KR], x, g, f_x, f_z)
        for i in range(5):
            c[K_TILT + i] = x[i]
        th = x[0]
        b_est = x[1]
    gyro_est = g - b_est
    rate_r = _wheel_rate(L, c, K_OBS_R, K_PREV_R, K_RATE_R, enc_r, first)
    rate_l = _wheel_rate(L, c, K_OBS_L, K_PREV_L, K_RATE_L, enc_l, first)
    half_track = L.P[I_R] / (2.0 * L.P[I_B])
    y[0] = th
    y[1] = gyro_est
    y[2] = 0.5 * (rate_r + rate_l) + gyro_est
    y[3] = half_track * (enc_r - enc_l)
    y[4] = half_track * (rate_r - rate_l)
    return th, b_est


@njit(cache=True)
def _wheel_rate(L, c, k_obs, k_prev, k_rate, angle, first):
    """One wheel's estimated rate relative to the body from its encoder reading."""
    Z = L.sense
    kind = Z[Z_SPEED]
    if kind == 0.0:
        rate, c[k_prev] = difference_step(L.Ts, c[k_prev], angle)
    elif kind == 1.0:
        prev_rate = 0.0 if first else c[k_rate]
        rate, c[k_prev] = lowpass_step(Z[Z_LP_A], L.Ts, c[k_prev], prev_rate, angle)
    else:
        res = L.enc_res
        if first:
            var0 = res * res / 12.0 + 1e-18
            x = (angle + 0.5 * res, 0.0, 0.0, var0, 0.0, 0.0, Z[Z_OBS_V0], 0.0,
                 100.0 * Z[Z_OBS_V0])  # fmt: skip
        else:
            x = (c[k_obs], c[k_obs + 1], c[k_obs + 2], c[k_obs + 3], c[k_obs + 4],
                 c[k_obs + 5], c[k_obs + 6], c[k_obs + 7], c[k_obs + 8])  # fmt: skip
            x = observer_step(L.Ts, Z[Z_OBS_Q], res, x, angle)
        for i in range(9):
            c[k_obs + i] = x[i]
        rate = x[1]
        c[k_prev] = angle
    c[k_rate] = rate
    return rate


@njit(cache=True)
def replay_io(L, c, raw, torque, ys, duties):
    """Replay the firmware's sensing and actuation over recorded raw readings.

    The readings are ``raw`` (rows of :data:`RAW_NAMES`) and the wheel torque commands
    (N m); it writes ``ys`` the measurements and ``duties`` the PWM duties (nominal motor
    ``act[A_NOM]``, estimated wheel rates), as the loop computes them. ``c`` holds the
    carried state (previous encoder readings).
    """
    res = L.enc_res
    Mn = L.act[A_NOM:A_SIZE]
    N = L.P[I_NG]
    for j in range(raw.shape[0]):
        r = raw[j]
        estimate(L, c, r[RAW_GYRO], r[RAW_ACCEL_X], r[RAW_ACCEL_Z], r[RAW_COUNT_R] * res,
                 r[RAW_COUNT_L] * res, j == 0, 0.0, ys[j])  # fmt: skip
        duties[j, 0] = torque_to_duty(Mn, N, torque[j, 0], c[K_RATE_R])
        duties[j, 1] = torque_to_duty(Mn, N, torque[j, 1], c[K_RATE_L])


# --------------------------------------------------------------------------------------
# Actuation: the torque held over the period, or the firmware's duties and the motors


#: :func:`mwip.sim.scenario.delay_split` compiled: ``(periods, rest)`` of a delay.
split_delay = njit(cache=True, inline="always")(delay_split)


@njit(cache=True, inline="always")
def held(c, lag, k_r, k_l):
    """Return the actuator input (right, left) commanded ``lag`` >= 1 samples ago.

    The last one is in slots ``k_r``, ``k_l`` of the carried state ``c`` (``K_UR``,
    ``K_UL`` for torques, ``K_DR``, ``K_DL`` for duties), older ones in the ring
    ``K_PENDING``. Over a period the loop applies the inputs of lags ``periods + 1``
    and ``periods`` (:func:`split_delay`), lag 0 being the new command.
    """
    if lag == 1:
        return c[k_r], c[k_l]
    i = K_PENDING + 2 * (lag - 2)
    return c[i], c[i + 1]


@njit(cache=True, inline="always")
def push(c, periods, k_r, k_l):
    """Age the held inputs by one sample before the new command is stored in ``k_r``, ``k_l``.

    The ring keeps lags 2 .. periods + 1, what the next period reads (:func:`held`); a
    delay of at most one period (``periods = 0``) keeps none and costs nothing.
    """
    for n in range(periods - 1, 0, -1):
        c[K_PENDING + 2 * n] = c[K_PENDING + 2 * n - 2]
        c[K_PENDING + 2 * n + 1] = c[K_PENDING + 2 * n - 1]
    if periods > 0:
        c[K_PENDING] = c[k_r]
        c[K_PENDING + 1] = c[k_l]


def lengthen_delay(c, periods_before, periods_after, motors):
    """Fill the ring for a delay lengthened mid-run (the live app) from ``periods_before``.

    :func:`push` kept only the lags the shorter delay read; the lags the longer one reads
    and nobody kept repeat the oldest kept input (the wheels keep it while the new
    delay's commands are on their way). ``motors``: whether ``c`` holds duties.
    """
    k_r, k_l = (K_DR, K_DL) if motors else (K_UR, K_UL)
    oldest = held(c, periods_before + 1, k_r, k_l)
    for lag in range(periods_before + 2, periods_after + 2):
        i = K_PENDING + 2 * (lag - 2)
        c[i], c[i + 1] = oldest


@njit(cache=True)
def advance(P, slope, s, ur_prev, ul_prev, ur, ul, n_delay, D, i0, n_sub, h):
    """Integrate over one sampling period: n_sub RK4 steps from global substep i0.

    The torque (ur, ul) takes effect after ``n_delay`` substeps; until then
    (``ur_prev``, ``ul_prev``) acts. :func:`sample_end` passes the delay's ``rest`` in
    the period and the two commands that act there (:func:`split_delay`).
    """
    for j in range(n_sub):
        d = D[i0 + j]
        a = ur_prev if j < n_delay else ur
        b = ul_prev if j < n_delay else ul
        s = rk4_step(
            P, slope, s, a, b, (d[0], d[1], d[2]), (d[3], d[4], d[5]), (d[6], d[7], d[8]), h
        )
    return s


@njit(cache=True, inline="always")
def _rows_per_sample(L):
    """Rows of ``L.D`` per sample: RK4 substeps, or with jitter the period's pieces."""
    return L.pieces.shape[1] if L.jitter.shape[0] > 0 else L.n_sub


@njit(cache=True)
def drive_period(L, c, s, d_r, d_l, j):
    """Drive the wheels in voltage mode over sample ``j``'s period.

    The duties ``d_r``, ``d_l`` are held after the actuation delay, the true motors
    driving the wheels in every RK4 stage; records the sample's actuator row and returns
    the state at the period's end (with sampling jitter, over the pieces of
    ``L.pieces[j]``, as :func:`sample_end` says).
    """
    jittered = L.jitter.shape[0] > 0
    n_pieces = _rows_per_sample(L)
    i0 = j * n_pieces
    periods, rest = split_delay(L.n_delay, L.n_sub)
    switch = L.switch[j] if jittered else rest
    first_r, first_l = held(c, periods + 1, K_DR, K_DL)
    then_r, then_l = (d_r, d_l) if periods == 0 else held(c, periods, K_DR, K_DL)
    record = L.aux.shape[0] > 0
    if record:
        now = _motor_at(L, c, s, first_r, first_l)
        a = L.aux[j]
        a[X_DUTY_R] = d_r
        a[X_DUTY_L] = d_l
        a[X_CURRENT_R] = now[2]
        a[X_CURRENT_L] = now[3]
        a[X_BUS_VOLTAGE] = now[6]
        a[X_AT_VOLTAGE_LIMIT] = 1.0 if (abs(d_r) >= AT_LIMIT or abs(d_l) >= AT_LIMIT) else 0.0
        imax = L.act[A_TRUE + I_IMAX] * AT_LIMIT
        a[X_AT_CURRENT_LIMIT] = 1.0 if (abs(now[2]) >= imax or abs(now[3]) >= imax) else 0.0
        a[X_WHEEL_TORQUE_R] = now[0]
        a[X_WHEEL_TORQUE_L] = now[1]
        for i in range(4):
            a[X_ENERGY_ELECTRICAL + i] = c[K_E + i]
    cur = (c[K_IR], c[K_IL])
    e = (c[K_E], c[K_E + 1], c[K_E + 2], c[K_E + 3])
    for m in range(n_pieces):
        h = L.pieces[j, m] if jittered else L.h
        if h > 0.0:
            d = L.D[i0 + m]
            a_r = first_r if m < switch else then_r
            a_l = first_l if m < switch else then_l
            s, cur, e = _motor_rk4(L, s, cur, e, a_r, a_l, (d[0], d[1], d[2]),
                                   (d[3], d[4], d[5]), (d[6], d[7], d[8]), h)  # fmt: skip
    c[K_IR], c[K_IL] = cur  # states when L > 0; unused (algebraic) when L = 0
    push(c, periods, K_DR, K_DL)
    c[K_DR] = d_r
    c[K_DL] = d_l
    for i in range(4):
        c[K_E + i] = e[i]
    return s


@njit(cache=True)
def _motor_at(L, c, s, d_r, d_l):
    """Both motors at state ``s`` with duties held: ``motor._drive``'s output."""
    Mp = L.act[A_TRUE:A_NOM]
    P = L.P
    w_r, w_l = shaft_speeds(P[I_NG], P[I_B] / P[I_R], s[3], s[4], s[5])
    return drive(Mp, P[I_NG], d_r, d_l, w_r, w_l, c[K_IR], c[K_IL])


@njit(cache=True)
def motor_deriv(L, s, i_r, i_l, d_r, d_l, tau):
    """Return the derivative of the 8-state, the currents and the energy accumulators.

    The motors are driven at duties (d_r, d_l).
    """
    Mp = L.act[A_TRUE:A_NOM]
    P = L.P
    N = P[I_NG]
    w_r, w_l = shaft_speeds(N, P[I_B] / P[I_R], s[3], s[4], s[5])
    out = drive(Mp, N, d_r, d_l, w_r, w_l, i_r, i_l)
    u_r, u_l = out[0], out[1]
    ds = deriv8(P, L.slope, s, u_r, u_l, tau[0], tau[1], tau[2])
    a_r, a_l = out[2], out[3]
    e_el = out[7] * a_r + out[8] * a_l
    e_cu = Mp[I_RES] * (a_r * a_r + a_l * a_l)
    e_fr = Mp[I_TC] * (math.tanh(w_r / Mp[I_WC]) * w_r + math.tanh(w_l / Mp[I_WC]) * w_l)
    e_me = (u_r * w_r + u_l * w_l) / N
    return ds, out[4], out[5], e_el, e_cu, e_fr, e_me


@njit(cache=True)
def _motor_rk4(L, s, cur, e, d_r, d_l, tau_a, tau_m, tau_b, h):
    """One RK4 step of the plant, the currents (when L > 0) and the energies."""
    inductive = L.act[A_TRUE + I_IND] > 0.0
    h2 = 0.5 * h
    k1 = motor_deriv(L, s, cur[0], cur[1], d_r, d_l, tau_a)
    s2 = _axpy(s, h2, k1[0])
    c2 = (cur[0] + h2 * k1[1], cur[1] + h2 * k1[2]) if inductive else cur
    k2 = motor_deriv(L, s2, c2[0], c2[1], d_r, d_l, tau_m)
    s3 = _axpy(s, h2, k2[0])
    c3 = (cur[0] + h2 * k2[1], cur[1] + h2 * k2[2]) if inductive else cur
    k3 = motor_deriv(L, s3, c3[0], c3[1], d_r, d_l, tau_m)
    s4 = _axpy(s, h, k3[0])
    c4 = (cur[0] + h * k3[1], cur[1] + h * k3[2]) if inductive else cur
    k4 = motor_deriv(L, s4, c4[0], c4[1], d_r, d_l, tau_b)
    h6 = h / 6.0
    sn = (
        s[0] + h6 * (k1[0][0] + 2.0 * k2[0][0] + 2.0 * k3[0][0] + k4[0][0]),
        s[1] + h6 * (k1[0][1] + 2.0 * k2[0][1] + 2.0 * k3[0][1] + k4[0][1]),
        s[2] + h6 * (k1[0][2] + 2.0 * k2[0][2] + 2.0 * k3[0][2] + k4[0][2]),
        s[3] + h6 * (k1[0][3] + 2.0 * k2[0][3] + 2.0 * k3[0][3] + k4[0][3]),
        s[4] + h6 * (k1[0][4] + 2.0 * k2[0][4] + 2.0 * k3[0][4] + k4[0][4]),
        s[5] + h6 * (k1[0][5] + 2.0 * k2[0][5] + 2.0 * k3[0][5] + k4[0][5]),
        s[6] + h6 * (k1[0][6] + 2.0 * k2[0][6] + 2.0 * k3[0][6] + k4[0][6]),
        s[7] + h6 * (k1[0][7] + 2.0 * k2[0][7] + 2.0 * k3[0][7] + k4[0][7]),
    )
    if inductive:
        cn = (
            cur[0] + h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            cur[1] + h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
        )
    else:
        cn = cur
    en = (
        e[0] + h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
        e[1] + h6 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
        e[2] + h6 * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]),
        e[3] + h6 * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6]),
    )
    return sn, cn, en


@njit(cache=True, inline="always")
def _axpy(s, a, d):
    return (
        s[0] + a * d[0], s[1] + a * d[1], s[2] + a * d[2], s[3] + a * d[3],
        s[4] + a * d[4], s[5] + a * d[5], s[6] + a * d[6], s[7] + a * d[7],
    )  # fmt: skip
