"""The kinematic planner: what a firmware (or PrusaSlicer's estimator) makes of a list of moves.

Input: `Parsed` — the move records the estimator's reader made (columns M_*), the limit sets
(rows, columns gcodegen.gcode.limits.L_*) and timed events. `plan` runs, vectorised over all moves:

1. `kinematics`: each move's length, cruise speed (feed capped per axis), acceleration (print /
   retract / travel, lowered so no axis exceeds its maximum) and the largest speed allowed at its
   start junction (classic jerk as Marlin and PrusaSlicer compute it, Marlin 2 junction deviation,
   or Klipper's square corner velocity).
2. `plan_exact`: the look-ahead (backward "can still brake" and forward "can reach" passes) in
   closed form: in squared speeds both passes are min-plus recurrences
   ``y_i = min(M_i, y_{i+1} + 2 a_i L_i)`` whose solution is a running minimum of ``M_j + S_j``
   (``S`` = prefix sum of ``2 a L``), so each pass is one `np.minimum.accumulate`. Stops are extra
   zero-speed nodes in the chain, which the running minimum cannot cross.
3. `trapezoid_times`: (entry, cruise, exit, accel, length) → seconds per move.

``planner="prusaslicer"`` replaces 1-2 by a faithful re-run of PrusaSlicer 2.5's GCodeProcessor
normal mode (its safe-feedrate rule, its forward-then-reverse pass order over a 256-block window
keeping 64 blocks). `waits` lays dwell and heater waits on the motion timeline (heaters heat while
moves run).

`motion` is the flavour's junction model (gcodegen.gcode.flavors.Flavor.motion): "marlin" or "klipper".
Units: mm, s, mm/s, mm/s², °C.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gcodegen.gcode.limits import (
    L_ACC, L_FEED, L_JD, L_JERK, L_MCR, L_MINF, L_MINT, L_PRINT, L_RETRACT, L_SCV, L_TRAVEL, MachineLimits,
)

PLANNERS = ("firmware", "prusaslicer")

#: °C a heater starts at (and cools down to) before any temperature command
AMBIENT_C = 25.0
#: Marlin's MINIMUM_PLANNER_SPEED (mm/s): the junction speed of a reversal under junction deviation
MINIMUM_PLANNER_SPEED = 0.05
#: Klipper's extruder instantaneous_corner_velocity default (mm/s)
KLIPPER_INSTANT_CORNER_V = 1.0
#: PrusaSlicer GCodeProcessor::TimeProcessor::Planner: window of blocks planned at once, blocks kept
PRUSA_REFRESH_THRESHOLD = 256
PRUSA_QUEUE_SIZE = 64

# move record columns
M_X, M_Y, M_Z, M_E, M_F, M_LIM, M_TYPE, M_LC, M_LCURA, M_STOP, M_WIPE, M_LINE, M_FLUSH = range(13)
M_SIZE = 13


@dataclass
class Parsed:
    """What the estimator's reader hands the planner."""

    rec: np.ndarray  # (N, 13) move records (columns M_*)
    start: np.ndarray  # (4,) machine position before the first move
    limit_rows: np.ndarray  # (K, L_SIZE)
    type_names: list[str]
    events: list[tuple]  # (move_index, kind, heater, value, wait_mode, type_id, lc, lcura)
    limits_from_gcode: bool
    warnings: list[str]
    limit_commands: tuple[str, ...] = ()  # the commands that set limits in the file, first use first


@dataclass
class Blocks:
    """Per planned block arrays, (N,) unless noted."""

    delta: np.ndarray  # (N, 4)
    length: np.ndarray  # XYZ length, or |E| for E-only moves
    cruise: np.ndarray  # nominal speed after per-axis caps
    accel: np.ndarray
    max_entry: np.ndarray  # largest speed at the start junction (stop rules applied)
    safe: np.ndarray  # classic-jerk safe speed (start from / stop to rest)
    stop: np.ndarray  # bool: the planner is empty before this block
    kind: np.ndarray  # int: 0 extrude, 1 travel, 2 retract (E only), 3 wipe
    feed: np.ndarray  # requested feed (after minimum feedrate)


KIND_NAMES = ("extrude", "travel", "retract", "wipe")


def kinematics(p: Parsed, motion: str, planner: str) -> tuple[Blocks, np.ndarray]:
    """Per-move speeds, accelerations and junction limits. Returns the blocks and the indices of
    the kept records (records that move nothing are dropped).

    Per-axis quantities are (4, N) arrays, one contiguous row per axis (X, Y, Z, E)."""
    rec = p.rec
    pts = np.vstack([p.start[None, :], rec[:, :4]])
    delta_all = np.diff(pts, axis=0)
    lxyz_all = np.sqrt(np.einsum("ij,ij->i", delta_all[:, :3], delta_all[:, :3]))
    length_all = np.where(lxyz_all > 0, lxyz_all, np.abs(delta_all[:, 3]))
    keep = np.flatnonzero(length_all > 0)
    if len(keep) == len(rec):  # (what the parser gives: it drops moves that go nowhere)
        kept, d, lxyz, L = rec, delta_all, lxyz_all, length_all
        stop = rec[:, M_STOP] > 0
        flush = rec[:, M_FLUSH] > 0
    else:
        kept, d, lxyz, L = rec[keep], delta_all[keep], lxyz_all[keep], length_all[keep]
        # a stop / flush requested before a dropped record applies to the next kept one
        stop_cs = np.concatenate([[0.0], np.cumsum(rec[:, M_STOP])])
        flush_cs = np.concatenate([[0.0], np.cumsum(rec[:, M_FLUSH])])
        prev_keep = np.concatenate([[-1], keep[:-1]])
        stop = (stop_cs[keep + 1] - stop_cs[prev_keep + 1]) > 0
        flush = (flush_cs[keep + 1] - flush_cs[prev_keep + 1]) > 0

    n = len(keep)
    lim = move_limits(p.limit_rows, kept[:, M_LIM])
    maxf = lim[:, L_FEED].T  # (4, N)
    maxa = lim[:, L_ACC].T
    jerk = lim[:, L_JERK].T
    d4 = np.ascontiguousarray(d.T)
    de = d4[3]
    xy_moves = (d4[0] != 0) | (d4[1] != 0)
    xyz_moves = lxyz > 0
    wipe = kept[:, M_WIPE] > 0

    # move kinds (reporting) and the acceleration each one gets
    kind = np.zeros(n, dtype=np.int8)
    if planner == "prusaslicer":
        travel = ((de < 0) & xyz_moves) | ((de > 0) & ~xy_moves & (d4[2] != 0)) | ((de == 0) & xyz_moves)
        travel &= ~wipe
        kind[travel] = 1
        kind[~xyz_moves] = 2
        kind[wipe & xyz_moves] = 3
        acc = np.where(kind == 1, lim[:, L_TRAVEL], np.where(kind == 2, lim[:, L_RETRACT], lim[:, L_PRINT]))
    else:
        kind[de == 0] = 1
        kind[~xyz_moves] = 2
        kind[(de < 0) & xyz_moves] = 3
        if motion == "klipper":
            acc = lim[:, L_PRINT].copy()  # Klipper: one acceleration for every move
        else:  # Marlin: no E steps -> travel, no XYZ steps -> retract, else print
            acc = np.where(de == 0, lim[:, L_TRAVEL], np.where(~xyz_moves, lim[:, L_RETRACT], lim[:, L_PRINT]))

    # requested speed, minimum feedrates
    feed = kept[:, M_F]
    feed = np.where(de == 0, np.maximum(feed, lim[:, L_MINT]), np.maximum(feed, lim[:, L_MINF]))
    ratio = np.abs(d4) / L  # (4, N) per-axis share of the path length
    with np.errstate(divide="ignore", invalid="ignore"):
        if motion == "klipper" and planner != "prusaslicer":
            cruise = np.minimum(feed, np.where(maxf[0] > 0, maxf[0], np.inf))
            zr = ratio[2]
            cruise = np.where((zr > 0) & (maxf[2] > 0), np.minimum(cruise, maxf[2] / zr), cruise)
            acc = np.where((zr > 0) & (maxa[2] > 0), np.minimum(acc, maxa[2] / zr), acc)
            eonly = ~xyz_moves
            cruise = np.where(eonly & (maxf[3] > 0), np.minimum(cruise, maxf[3]), cruise)
            acc = np.where(eonly & (maxa[3] > 0), np.minimum(acc, maxa[3]), acc)
        else:
            factor = 1.0
            for ax in range(4):
                r, mf = ratio[ax], maxf[ax]
                factor = np.minimum(factor, np.where((r > 0) & (mf > 0), mf / (feed * r), np.inf))
            cruise = feed * factor
            if planner == "prusaslicer":
                # PrusaSlicer 2.4/2.5: an axis over its limit sets the move's acceleration to that
                # axis limit itself (not to limit / share, as Marlin does), axis by axis
                for ax in range(4):
                    acc = np.where(acc * ratio[ax] > maxa[ax], maxa[ax], acc)
            else:
                for ax in range(4):
                    r, ma = ratio[ax], maxa[ax]
                    acc = np.minimum(acc, np.where((r > 0) & (ma > 0), ma / r, np.inf))
    acc = np.where(acc > 0, acc, 1e9)  # 0 acceleration: treat as instantaneous (PrusaSlicer: no ramps)

    vel = d4 * (cruise / L)  # (4, N) signed axis speeds at cruise

    # classic jerk safe speed: the speed the block may start from rest / stop to rest at
    safe = cruise
    with np.errstate(divide="ignore", invalid="ignore"):
        for ax in range(4):
            v, j = np.abs(vel[ax]), jerk[ax]
            limit = j if planner == "prusaslicer" else cruise * j / v
            safe = np.minimum(safe, np.where(v > j, limit, np.inf))

    prev_ok = np.zeros(n, dtype=bool)
    if planner == "prusaslicer":
        stop = flush.copy()
        stop[0] = True
    prev_ok[1:] = ~stop[1:]

    jd = lim[:, L_JD]
    if motion == "klipper" and planner != "prusaslicer":
        max_entry2 = junction_scv(d, L, lxyz, cruise, acc, lim, prev_ok)
        safe_start = np.zeros(n)
    elif planner != "prusaslicer" and np.any(jd > 0):
        max_entry2 = junction_jd(d, L, cruise, acc, maxa.T, jd, prev_ok)
        use_jerk = jd <= 0
        if np.any(use_jerk):
            mj2 = junction_jerk(vel, cruise, feed, safe, jerk, prev_ok, planner) ** 2
            max_entry2 = np.where(use_jerk, mj2, max_entry2)
        safe_start = np.where(use_jerk, safe, 0.0)
    else:
        max_entry2 = junction_jerk(vel, cruise, feed, safe, jerk, prev_ok, planner) ** 2
        safe_start = safe
    max_entry2 = np.where(prev_ok, max_entry2, safe_start**2)
    blocks = Blocks(
        delta=d,
        length=L,
        cruise=cruise,
        accel=acc,
        max_entry=np.sqrt(max_entry2),
        safe=safe,
        stop=~prev_ok,
        kind=kind,
        feed=feed,
    )
    return blocks, keep


def move_limits(limit_rows: np.ndarray, lim_ids: np.ndarray) -> np.ndarray:
    """(N, L_SIZE) limit set of each move from its (N,) float limit ids; a read-only broadcast of
    one row when every move has the same set (the usual case: no copy)."""
    ids = lim_ids.astype(np.intp)
    if len(ids) and ids.min() == ids.max():
        return np.broadcast_to(limit_rows[ids[0]], (len(ids), limit_rows.shape[1]))
    return limit_rows[ids]


def junction_jerk(vel, cruise, feed, safe, jerk, prev_ok, planner) -> np.ndarray:
    """Classic jerk junction speed between block i-1 and i (Marlin 2 / Prusa firmware rule,
    as PrusaSlicer's GCodeProcessor::process_G1 also computes it). Entry 0 is unused.

    vel, jerk: (4, N) signed axis speeds at cruise and jerk limits, mm/s; the others (N,)."""
    n = len(cruise)
    vmax = safe.copy()
    if n < 2:
        return vmax
    # PrusaSlicer compares the previous block's *requested* feed, Marlin its nominal speed
    prev_speed = feed[:-1] if planner == "prusaslicer" else cruise[:-1]
    cur = cruise[1:]
    ok = prev_ok[1:] & (prev_speed > 1e-4)
    prev_larger = prev_speed > cur
    with np.errstate(divide="ignore", invalid="ignore"):
        smaller = np.where(prev_larger, cur / prev_speed, 1.0)
    vj = np.where(prev_larger, cur, prev_speed)
    v_factor = np.ones(n - 1)
    limited = np.zeros(n - 1, dtype=bool)
    for a in range(4):
        # (v_factor is exactly 1 where no axis limited yet)
        v_exit = vel[a, :-1] * smaller * v_factor
        v_entry = vel[a, 1:] * v_factor
        coast_hi = (v_entry > 0) | (v_exit < 0)
        coast_lo = (v_entry < 0) | (v_exit > 0)
        j = np.where(
            v_exit > v_entry,
            np.where(coast_hi, v_exit - v_entry, np.maximum(v_exit, -v_entry)),
            np.where(coast_lo, v_entry - v_exit, np.maximum(-v_exit, v_entry)),
        )
        over = j > jerk[a, 1:]
        with np.errstate(divide="ignore", invalid="ignore"):
            v_factor = np.where(over, v_factor * jerk[a, 1:] / j, v_factor)
        limited |= over
    vj = np.where(limited, vj * v_factor, vj)
    # not coasting: the machine stops and starts anyway, better start the segment at its safe speed
    thr = vj * 0.99
    vj = np.where((safe[:-1] > thr) & (safe[1:] > thr), safe[1:], vj)
    vmax[1:] = np.where(ok, vj, safe[1:])
    return vmax


def junction_jd(d, L, cruise, acc, maxa, jd, prev_ok) -> np.ndarray:
    """Marlin 2 junction deviation: squared junction speed between block i-1 and i."""
    n = len(L)
    out = np.zeros(n)
    if n < 2:
        return out
    # Marlin normalises the XYZE vector when the block extrudes (the E share is small)
    norm4 = np.sqrt(np.einsum("ij,ij->i", d, d))
    u = np.where((d[:, 3] != 0)[:, None], d / norm4[:, None], d / L[:, None])
    up, uc = u[:-1], u[1:]
    cos_t = -np.einsum("ij,ij->i", up, uc)
    reverse = cos_t > 0.999999
    cos_t = np.clip(cos_t, -0.999999, 1.0)  # (and no rounding above 1)
    ju = uc - up
    jn = np.sqrt(np.einsum("ij,ij->i", ju, ju))
    with np.errstate(divide="ignore", invalid="ignore"):
        ju = np.where(jn[:, None] > 0, np.abs(ju) / jn[:, None], 0.0)
        jacc = np.minimum(acc[1:], np.where((ju > 0) & (maxa[1:] > 0), maxa[1:] / ju, np.inf).min(axis=1))
    sin_d2 = np.sqrt(0.5 * (1.0 - cos_t))
    v2 = jacc * jd[1:] * sin_d2 / (1.0 - sin_d2)
    # small segments of a gentle curve: the speed an arc through them allows
    small = (L[1:] < 1.0) & (cos_t < -0.7071067812)
    theta = np.arccos(np.clip(-cos_t, -1.0, 1.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        limit = np.where(theta > 0, L[1:] * jacc / theta, np.inf)
    v2 = np.where(small, np.minimum(v2, limit), v2)
    v2 = np.where(reverse, MINIMUM_PLANNER_SPEED**2, v2)
    v2 = np.minimum(v2, np.minimum(cruise[1:] ** 2, cruise[:-1] ** 2))
    out[1:] = np.where(prev_ok[1:], v2, 0.0)
    return out


def junction_scv(d, L, lxyz, cruise, acc, lim, prev_ok) -> np.ndarray:
    """Klipper toolhead.py Move.calc_junction: squared junction speed from square_corner_velocity."""
    n = len(L)
    out = np.zeros(n)
    if n < 2:
        return out
    scv = lim[:, L_SCV]
    max_accel = np.maximum(lim[:, L_PRINT], 1e-9)
    jdev = scv**2 * (math.sqrt(2.0) - 1.0) / max_accel
    r = d / L[:, None]  # axes_r (E share included)
    kin = lxyz > 0
    cos_t = -np.einsum("ij,ij->i", r[:-1, :3], r[1:, :3])
    straight_back = cos_t > 0.999999
    cos_t = np.clip(cos_t, -0.999999, 1.0)  # (and no rounding above 1)
    sin_d2 = np.sqrt(0.5 * (1.0 - cos_t))
    R = sin_d2 / (1.0 - sin_d2)
    tan_d2 = sin_d2 / np.sqrt(0.5 * (1.0 + cos_t))
    diff_e = np.abs(r[1:, 3] - r[:-1, 3])
    with np.errstate(divide="ignore"):
        ext_v2 = np.where(diff_e > 0, (KLIPPER_INSTANT_CORNER_V / diff_e) ** 2, np.inf)
    v2 = np.minimum.reduce(
        [
            R * jdev[1:] * acc[1:],
            R * jdev[:-1] * acc[:-1],
            0.5 * L[1:] * tan_d2 * acc[1:],
            0.5 * L[:-1] * tan_d2 * acc[:-1],
            ext_v2,
            cruise[1:] ** 2,
            cruise[:-1] ** 2,
        ]
    )
    v2 = np.where(straight_back | ~kin[1:] | ~kin[:-1], 0.0, v2)
    out[1:] = np.where(prev_ok[1:], v2, 0.0)
    return out


# --------------------------------------------------------------------------------------------
# look-ahead


def plan_exact(max_entry2: np.ndarray, c: np.ndarray, stop: np.ndarray) -> np.ndarray:
    """Junction speeds² of the time-optimal plan (what the firmware's backward + forward passes
    converge to over the whole list): entry_i = min(max_entry2_i, what block i can still brake
    from, what the blocks before can reach).

    Args:
        max_entry2: (N,) largest squared speed at the start of each block.
        c: (N,) 2·a·L of each block (how much v² it can gain or shed).
        stop: (N,) bool, the planner is empty before block i (block i-1 ends at rest); block 0
            always starts a segment.
    Returns:
        (N, 2) squared (entry, exit) speed of each block.
    """
    n = len(c)
    if n == 0:
        return np.zeros((0, 2))
    stop = np.asarray(stop, dtype=bool).copy()
    stop[0] = True
    # node chain: the entries of one segment's blocks, then a rest node; then the next segment
    node_of_block = np.arange(n) + np.cumsum(stop) - 1
    n_nodes = n + int(stop.sum())
    is_block = np.zeros(n_nodes, dtype=bool)
    is_block[node_of_block] = True
    M = np.zeros(n_nodes)  # rest nodes: speed 0
    M[node_of_block] = max_entry2
    link_rev = np.zeros(n_nodes)  # v² a link from node k to k+1 can shed (backward) ...
    link_rev[node_of_block] = c
    link_fwd = link_rev.copy()  # ... or gain (forward)
    # out of a rest node the next segment may start at its own start speed (classic jerk)
    rest = np.flatnonzero(~is_block)[:-1]
    link_fwd[rest] = M[rest + 1]
    # backward: y_k = min(M_k, y_{k+1} + link_k)  =>  y_k = min_{j>=k}(M_j + S_j) - S_k
    S = np.concatenate([[0.0], np.cumsum(link_rev[:-1])])
    y = np.minimum.accumulate((M + S)[::-1])[::-1] - S
    # forward: z_{k+1} = min(y_{k+1}, z_k + link_k)  =>  z_k = Sf_k + min_{j<=k}(y_j - Sf_j)
    # (a rest node, at 0, is a barrier neither running minimum can cross)
    Sf = np.concatenate([[0.0], np.cumsum(link_fwd[:-1])])
    z = Sf + np.minimum.accumulate(y - Sf)
    # no junction exceeds its own limit; clamping also removes the prefix sums' rounding noise
    # where the limit is 0 (rest nodes, starts from rest)
    z = np.clip(z, 0.0, M)
    return np.stack([z[node_of_block], z[node_of_block + 1]], axis=1)


def trapezoid_times(L, v0, vc, v1, a) -> tuple[np.ndarray, np.ndarray]:
    """Seconds of trapezoidal (or triangular) moves, and their (entry, peak, exit) speeds (N, 3).

    A plan that cannot be met (exit out of reach of the entry) is handled as PrusaSlicer does:
    accelerate or brake over the whole length, ending at whatever speed that gives."""
    v0 = np.minimum(v0, vc)
    v1 = np.minimum(v1, vc)
    acc_d = np.maximum(0.0, (vc * vc - v0 * v0) / (2.0 * a))
    dec_d = np.maximum(0.0, (vc * vc - v1 * v1) / (2.0 * a))
    cruise_d = L - acc_d - dec_d
    tri = cruise_d < 0
    acc_d = np.where(tri, np.clip((2.0 * a * L - v0 * v0 + v1 * v1) / (4.0 * a), 0.0, L), acc_d)
    cruise_d = np.where(tri, 0.0, cruise_d)
    peak = np.where(tri, np.sqrt(np.maximum(0.0, v0 * v0 + 2.0 * a * acc_d)), vc)
    dec_len = np.maximum(0.0, L - acc_d - cruise_d)
    end2 = peak * peak - 2.0 * a * dec_len
    # a plan that brakes to v1 ends at v1 exactly (no sqrt of rounding noise); one that cannot
    # reach v1 (PrusaSlicer's plans can ask for that) ends where braking or accelerating got it
    v_end = np.where(np.abs(end2 - v1 * v1) <= 1e-9 * peak * peak, v1, np.sqrt(np.maximum(0.0, end2)))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_cruise = np.where(peak > 0, cruise_d / peak, 0.0)
    return (peak - v0) / a + t_cruise + (peak - v_end) / a, np.stack([v0, peak, v_end], axis=1)


def plan_prusaslicer(b: Blocks, flush: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PrusaSlicer 2.5 GCodeProcessor normal mode, block by block.

    Returns (entry, exit, processed) per block: the speeds its trapezoid was last computed with,
    and whether the block was ever timed (a lone block at the very end is not).
    """
    n = len(b.length)
    L = b.length.tolist()
    a = b.accel.tolist()
    cruise = b.cruise
    safe = b.safe.tolist()
    maxe = b.max_entry.tolist()
    # block creation: entry = min(vmax_junction, v_allowable), nominal_length flag
    v_allow = np.sqrt(b.safe**2 + 2.0 * b.accel * b.length)
    ent = np.minimum(b.max_entry, v_allow).tolist()
    nominal = (cruise <= v_allow).tolist()
    used_en = [0.0] * n
    used_ex = [0.0] * n
    done = [False] * n
    rec = [True] * n
    sqrt = math.sqrt

    def window(s: int, e: int, keep: int) -> None:
        if e - s < 2:
            return
        # forward pass (PrusaSlicer 2.5 runs it before the reverse pass)
        for i in range(s, e - 1):
            if not nominal[i] and ent[i] < ent[i + 1]:
                v = sqrt(ent[i] * ent[i] + 2.0 * a[i] * L[i])
                if v < ent[i + 1]:
                    ent[i + 1] = v
                    rec[i + 1] = True
        # reverse pass
        for i in range(e - 1, s, -1):
            j = i - 1
            if ent[j] != maxe[j]:
                if not nominal[j] and maxe[j] > ent[i]:
                    v = sqrt(ent[i] * ent[i] + 2.0 * a[j] * L[j])
                    ent[j] = v if v < maxe[j] else maxe[j]
                else:
                    ent[j] = maxe[j]
                rec[j] = True
        for i in range(s, e - 1):
            if rec[i] or rec[i + 1]:
                used_en[i] = ent[i]
                used_ex[i] = ent[i + 1]
                rec[i] = False
        used_en[e - 1] = ent[e - 1]
        used_ex[e - 1] = safe[e - 1]
        rec[e - 1] = False
        for i in range(s, e - keep):
            done[i] = True

    s = 0
    for i in range(n):
        if i > 0 and flush[i]:
            if i - s >= 2:
                window(s, i, 0)
                s = i
        if i + 1 - s > PRUSA_REFRESH_THRESHOLD:
            window(s, i + 1, PRUSA_QUEUE_SIZE)
            s = i + 1 - PRUSA_QUEUE_SIZE
    window(s, n, 0)
    return np.array(used_en), np.array(used_ex), np.array(done, dtype=bool)


# --------------------------------------------------------------------------------------------
# heaters and dwell


def waits(events, keep: np.ndarray, motion_cum: np.ndarray, limits: MachineLimits) -> list[tuple[float, str, int, int, int, int]]:
    """Lay dwell and heater waits on the motion timeline.

    Returns (seconds, "Dwell" | "Heating", type_id, lc, lcura, block index after it) for every
    wait with time > 0. keep: (n,) sorted indices of the records that became blocks; an event's
    record index (the number of records before it) maps to the first block at or after it.
    Heaters move linearly toward their target at the heat-up rate (cooling at the same rate,
    never below ambient) while the machine moves.
    """
    heaters: dict[str, list[float]] = {}  # name -> [temperature, target, time]
    out = []
    clock_extra = 0.0

    def rate(name):
        return limits.heatup_rate_bed if name == "BED" else limits.heatup_rate_hotend

    def advance(name, now):
        h = heaters.setdefault(name, [AMBIENT_C, AMBIENT_C, 0.0])
        temp, target, t0 = h
        goal = max(target, AMBIENT_C)
        step = rate(name) * max(0.0, now - t0)
        if temp < goal:
            temp = min(goal, temp + step)
        elif temp > goal:
            temp = max(goal, temp - step)
        h[0], h[2] = temp, now
        return h

    for move_idx, kind, heater, value, mode, type_id, lc, lcura in events:
        k = np.searchsorted(keep, move_idx)  # the first planned block at or after the record
        now = motion_cum[k] + clock_extra
        if kind == "dwell":
            if value > 0:
                out.append((value, "Dwell", type_id, lc, lcura, int(k)))
                clock_extra += value
            continue
        h = advance(heater, now)
        if value is not None:
            h[1] = value
        if kind == "set":
            continue
        target = h[1]
        r = rate(heater)
        if target <= AMBIENT_C or r <= 0:
            continue
        gap = target - h[0]
        if mode == "heat" and gap <= 0:
            continue
        wait = abs(gap) / r
        if wait > 0:
            out.append((wait, "Heating", type_id, lc, lcura, int(k)))
            clock_extra += wait
            h[0], h[2] = target, now + wait
    return out


# --------------------------------------------------------------------------------------------
# entry points



def plan(parsed: Parsed, motion: str, planner: str) -> tuple[Blocks | None, np.ndarray, np.ndarray, np.ndarray]:
    """Plan every move of `parsed`: (blocks, keep, times, speeds).

    keep: (n,) indices of the records planned (those that move); times: (n,) s per block;
    speeds: (n, 3) entry, peak and exit speed, mm/s. blocks is None when nothing moves.
    """
    rec = parsed.rec
    if not len(rec):
        return None, np.zeros(0, dtype=np.intp), np.zeros(0), np.zeros((0, 3))
    blocks, keep = kinematics(parsed, motion, planner)
    n = len(keep)
    if not n:
        return blocks, keep, np.zeros(0), np.zeros((0, 3))
    kept = rec if n == len(rec) else rec[keep]
    if planner == "prusaslicer":
        flush_cs = np.concatenate([[0.0], np.cumsum(rec[:, M_FLUSH])])
        prev_keep = np.concatenate([[-1], keep[:-1]])
        flush = (flush_cs[keep + 1] - flush_cs[prev_keep + 1]) > 0
        en, ex, done = plan_prusaslicer(blocks, flush)
        times, speeds = trapezoid_times(blocks.length, en, blocks.cruise, ex, blocks.accel)
        return blocks, keep, np.where(done, times, 0.0), speeds
    c = 2.0 * blocks.accel * blocks.length
    max_entry2 = blocks.max_entry**2
    planned = plan_exact(max_entry2, c, blocks.stop)
    cruise = blocks.cruise
    if motion == "klipper":
        # Klipper's minimum_cruise_ratio: a move's peak is what it reaches accelerating and
        # braking at accel·(1 - ratio) between the (smoothed) junction speeds
        lim = move_limits(parsed.limit_rows, kept[:, M_LIM])
        a_d = blocks.accel * (1.0 - lim[:, L_MCR])
        sm = plan_exact(max_entry2, 2.0 * a_d * blocks.length, blocks.stop)
        peak2 = np.minimum(cruise**2, 0.5 * (sm[:, 0] + sm[:, 1]) + a_d * blocks.length)
        m2 = np.minimum(max_entry2, peak2)
        m2[1:] = np.minimum(m2[1:], np.where(blocks.stop[1:], np.inf, peak2[:-1]))
        planned = plan_exact(m2, c, blocks.stop)
        cruise = np.sqrt(peak2)
    times, speeds = trapezoid_times(blocks.length, np.sqrt(planned[:, 0]), cruise, np.sqrt(planned[:, 1]), blocks.accel)
    return blocks, keep, times, speeds
