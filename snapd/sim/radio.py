"""The radio channel between motes: log-distance path loss, shadowing, fading, loss.

Received power of a frame from node i at node j, at time t (dB):

    P_ij(t) = P0 + dP_tx(i) + o_tx(i) + o_rx(j) - 10 n_p log10(d_ij / 1 m) - W_ij
              + S_ij + A_ij + F_ij(t) + D_ij(t) + e

- P0: received power at 1 m at the nominal transmit power; dP_tx the change for another CC1000
  PA setting; o_tx, o_rx static per-node offsets (a biased sensor adds to o_tx);
- W_ij: the loss of every wall the line of sight crosses;
- S_ij = S_ji: static log-normal shadowing (symmetric), A_ij: its smaller asymmetric part;
  on a channel c other than the home channel, S_ij(c) = C_ij + M_ij(c): a part C common to
  all channels and a frequency-selective multipath part M per (link, channel), with
  Var C / Var S = ``channel_shared`` (0.63, measured at 2.4 GHz: 6.1 dB shared, 4.7 dB per
  channel). The home channel's S_ij is exactly the single-channel draw (C and M(home) are
  drawn conditionally on it), so one-channel results do not depend on the split;
- F, D: temporally correlated fading of the (undirected) link, two AR(1) processes, one fast and
  one slow (drift), with the correlation times fitted to real Mica2 traces (``traces.py``);
- e: white measurement noise of each reading.

A frame is received with probability 1 / (1 + exp(-(P - sensitivity) / width)): certain well
above the floor, a coin toss at it, and since F and D are correlated in time, losses come in
bursts as a link fades. Readings are whole dBm, or the CC1000's 10-bit ADC value at the
receiver's battery voltage. Arrays are indexed by node *index* (0..N-1), not id.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from snapd.estimator import dbm_to_adc

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

MIN_DISTANCE_M = 0.1
"""Distances below this are clamped (two motes cannot share a spot; log10 would blow up)."""

CHANNEL_SHARED = 6.1**2 / (6.1**2 + 4.7**2)
"""The 2.4 GHz measurement (8 channels, all pairs): per link 6.1 dB shared by all channels and
4.7 dB per (link, channel); 0.627 of the variance is shared. Used for the CC1000 at 433 MHz
too, for want of a measurement there (docs/simulator.md)."""

_PA_TABLE = ((0x01, -20.0), (0x0F, -5.0), (0x80, 0.0), (0xFF, 10.0))
"""CC1000 PA_POW register -> output power (dBm) at 433 MHz, interpolated between these points
(approximately the datasheet's curve; the simulator needs its shape, not its decimals)."""


def pa_output_dbm(setting: int) -> float:
    """Output power in dBm of a CC1000 PA_POW setting (1..255); 0 turns the transmitter off."""
    if setting <= 0:
        return -math.inf
    xs = [p[0] for p in _PA_TABLE]
    ys = [p[1] for p in _PA_TABLE]
    return float(np.interp(float(setting), xs, ys))


@dataclass(frozen=True, slots=True)
class Wall:
    x1: float
    y1: float
    x2: float
    y2: float
    loss_db: float


@dataclass(frozen=True, slots=True)
class RadioParams:
    """One environment's radio: every figure in dB, dBm, seconds or metres."""

    p0_dbm: float = -45.0
    n_p: float = 2.3
    shadowing_db: float = 3.0
    asymmetry_db: float = 1.0
    fading_db: float = 1.5
    fading_tau_s: float = 11.7
    drift_db: float = 1.0
    drift_tau_s: float = 141.0
    noise_db: float = 0.5
    tx_offset_db: float = 1.0
    rx_offset_db: float = 1.0
    sensitivity_dbm: float = -98.0
    loss_width_db: float = 1.5
    nominal_tx_power: int = 0x80
    band_mhz: int = 433
    channel_shared: float = CHANNEL_SHARED
    """Share of the link shadowing's variance common to every channel (the rest is per channel)."""
    walls: tuple[Wall, ...] = ()

    @property
    def static_sigma_db(self) -> float:
        """Spread of a link's mean about the path-loss line within one round (what calibration sees)."""
        return math.sqrt(
            self.shadowing_db**2
            + self.asymmetry_db**2
            + self.tx_offset_db**2
            + self.rx_offset_db**2
            + self.drift_db**2
        )


def wall_loss_db(p: FloatArray, q: FloatArray, walls: tuple[Wall, ...]) -> FloatArray:
    """Total loss of the walls crossed by each segment p[k] -> q[k] (shape (M, 2) each)."""
    out = np.zeros(p.shape[0])
    if not walls:
        return out
    w = np.array([[x.x1, x.y1, x.x2, x.y2] for x in walls])
    loss = np.array([x.loss_db for x in walls])
    a = w[None, :, 0:2]
    b = w[None, :, 2:4]
    pp = p[:, None, :]
    qq = q[:, None, :]

    def cross(o: FloatArray, u: FloatArray, v: FloatArray) -> FloatArray:
        return (u[..., 0] - o[..., 0]) * (v[..., 1] - o[..., 1]) - (u[..., 1] - o[..., 1]) * (
            v[..., 0] - o[..., 0]
        )

    # Proper crossing: p and q on opposite sides of the wall, and the wall's ends on opposite
    # sides of pq (touching an end does not count, so a mote on a wall is not behind it).
    d1 = cross(a, b, pp)
    d2 = cross(a, b, qq)
    d3 = cross(pp, qq, a)
    d4 = cross(pp, qq, b)
    hit = (d1 * d2 < 0) & (d3 * d4 < 0)
    out += (hit * loss[None, :]).sum(axis=1)
    return out


def receive_probability(power_dbm: FloatArray, params: RadioParams) -> FloatArray:
    """Chance that a frame arriving at this power is received (the gray zone is ``loss_width_db``)."""
    margin = (power_dbm - params.sensitivity_dbm) / params.loss_width_db
    return 1.0 / (1.0 + np.exp(-np.clip(margin, -50.0, 50.0)))


def quantize(power_dbm: FloatArray, kind: str, battery_mv: float, band_mhz: int = 433) -> IntArray:
    """Readings as a node reports them: whole dBm, or the 10-bit CC1000 ADC value (0..1023)."""
    if kind == "dbm":
        return np.rint(power_dbm).astype(np.int64)
    adc = dbm_to_adc_array(power_dbm, battery_mv, band_mhz)
    return np.clip(np.rint(adc), 0, 1023).astype(np.int64)


def dbm_to_adc_array(power_dbm: FloatArray, battery_mv: float, band_mhz: int = 433) -> FloatArray:
    # dbm_to_adc is affine in dBm: evaluate it at two points instead of per element.
    zero = dbm_to_adc(0.0, battery_mv, band_mhz=band_mhz)
    slope = dbm_to_adc(1.0, battery_mv, band_mhz=band_mhz) - zero
    return zero + slope * power_dbm


class RadioChannel:
    """The static and time-varying parts of every link among N nodes.

    Owns its random generator; given the same seed and the same sequence of calls, it gives
    the same values. Fading state is kept per undirected link: (value, time of last draw).
    """

    def __init__(
        self,
        params: RadioParams,
        n: int,
        rng: np.random.Generator,
        tx_bias_db: FloatArray,
        *,
        home_channel: int = 1,
        channel_seed: int = 0,
    ) -> None:
        self.params = params
        self.n = n
        self.rng = rng
        upper = np.triu(rng.normal(0.0, params.shadowing_db, (n, n)), 1)
        self._symmetric: FloatArray = upper + upper.T
        self.shadow: FloatArray = self._symmetric + rng.normal(0.0, params.asymmetry_db, (n, n))
        np.fill_diagonal(self.shadow, 0.0)
        self.tx_offset: FloatArray = rng.normal(0.0, params.tx_offset_db, n) + tx_bias_db
        self.rx_offset: FloatArray = rng.normal(0.0, params.rx_offset_db, n)
        self._fast = _Ar1(n, params.fading_db, params.fading_tau_s, rng)
        self._slow = _Ar1(n, params.drift_db, params.drift_tau_s, rng)
        self.home_channel = home_channel
        # The other channels' draws come from a generator of their own, so that a one-channel
        # run draws exactly what it drew before channels existed.
        self._channel_rng = np.random.default_rng([channel_seed, 0x15])
        self._common: FloatArray | None = None
        self._shadows: dict[int, FloatArray] = {home_channel: self.shadow}

    def shadow_on(self, channel: int) -> FloatArray:
        """The static shadowing matrix on ``channel`` (the home channel's is ``shadow``)."""
        got = self._shadows.get(channel)
        if got is not None:
            return got
        prm, n = self.params, self.n
        rho = min(max(prm.channel_shared, 0.0), 1.0)
        if self._common is None:
            # C given S(home) = C + M(home): E[C | S] = rho S, Var[C | S] = rho (1 - rho) sigma^2.
            z = np.triu(self._channel_rng.normal(0.0, 1.0, (n, n)), 1)
            z = z + z.T
            self._common = rho * self._symmetric + math.sqrt(rho * (1.0 - rho)) * prm.shadowing_db * z
        m = np.triu(self._channel_rng.normal(0.0, math.sqrt(1.0 - rho) * prm.shadowing_db, (n, n)), 1)
        asymmetric = self.shadow - self._symmetric
        out: FloatArray = self._common + m + m.T + asymmetric
        np.fill_diagonal(out, 0.0)
        self._shadows[channel] = out
        return out

    def mean_power(
        self,
        tx: IntArray,
        rx: IntArray,
        p_tx: FloatArray,
        p_rx: FloatArray,
        tx_power_dbm: FloatArray,
        channel: int | None = None,
    ) -> FloatArray:
        """Static received power (dBm) of frames from ``tx[k]`` at ``rx[k]``, shape (M,).

        ``p_tx`` and ``p_rx`` are the positions, shape (M, 2), at the time of each frame (a moving
        node has a position per time); ``tx_power_dbm[k]`` is the transmitter's PA output;
        ``channel`` the radio channel (None: the home channel).
        """
        shadow = self.shadow if channel is None else self.shadow_on(channel)
        prm = self.params
        d = np.maximum(np.hypot(*(p_rx - p_tx).T), MIN_DISTANCE_M)
        nominal = pa_output_dbm(prm.nominal_tx_power)
        power: FloatArray = (
            prm.p0_dbm
            + (tx_power_dbm - nominal)
            + self.tx_offset[tx]
            + self.rx_offset[rx]
            - 10.0 * prm.n_p * np.log10(d)
            - wall_loss_db(p_tx, p_rx, prm.walls)
            + shadow[tx, rx]
        )
        return power

    def fading(self, a: int, peers: IntArray, times: FloatArray) -> FloatArray:
        """Fading (dB) of the links a-peers[k] at ``times[k, :]`` (ascending per row); advances state."""
        return self._fast.draw(a, peers, times) + self._slow.draw(a, peers, times)

    def noise(self, shape: tuple[int, ...]) -> FloatArray:
        return self.rng.normal(0.0, self.params.noise_db, shape)

    def received(self, power_dbm: FloatArray) -> npt.NDArray[np.bool_]:
        return self.rng.random(power_dbm.shape) < receive_probability(power_dbm, self.params)


class _Ar1:
    """A stationary Gauss-Markov process per undirected link, sampled at arbitrary times."""

    def __init__(self, n: int, sigma: float, tau_s: float, rng: np.random.Generator) -> None:
        self.sigma = sigma
        self.tau_s = tau_s
        self.rng = rng
        upper = np.triu(rng.normal(0.0, sigma, (n, n)), 1)
        self.value: FloatArray = upper + upper.T
        self.time: FloatArray = np.zeros((n, n))

    def draw(self, a: int, peers: IntArray, times: FloatArray) -> FloatArray:
        if self.sigma == 0.0:
            return np.zeros(times.shape)
        out = np.empty(times.shape)
        x = self.value[a, peers].copy()
        last = self.time[a, peers].copy()
        for k in range(times.shape[1]):
            # x(t + dt) = rho x(t) + sqrt(1 - rho^2) sigma e, rho = exp(-dt / tau): exact for any dt.
            rho = np.exp(-np.maximum(times[:, k] - last, 0.0) / self.tau_s)
            x = rho * x + np.sqrt(1.0 - rho**2) * self.sigma * self.rng.standard_normal(x.shape)
            out[:, k] = x
            last = times[:, k]
        self.value[a, peers] = x
        self.value[peers, a] = x
        self.time[a, peers] = last
        self.time[peers, a] = last
        return out


class BurstLoss:
    """Extra loss in bursts: a two-state (Gilbert-Elliott) chain per undirected link.

    In the bad state every frame is lost, in the good state none; the chain leaves the bad
    state with probability 1 / ``burst`` per frame and enters it so that the long-run lost
    fraction is ``prob``. ``only`` restricts it to the links of one node index.
    """

    def __init__(
        self, n: int, prob: float, burst: float, rng: np.random.Generator, only: int | None = None
    ) -> None:
        if not 0.0 <= prob < 1.0 or burst < 1.0:
            raise ValueError(f"need 0 <= prob < 1 and burst >= 1, not {prob}, {burst}")
        self.p_leave = 1.0 / burst
        self.p_enter = min(1.0, prob * self.p_leave / (1.0 - prob))
        self.only = only
        self.rng = rng
        self.bad = np.zeros((n, n), dtype=bool)

    def step(self, a: int, peers: IntArray, frames: int) -> BoolArray:
        """Lost[peer, frame] for ``frames`` consecutive frames on each link a-peer."""
        lost = np.zeros((peers.size, frames), dtype=bool)
        applies = np.ones(peers.size, dtype=bool)
        if self.only is not None:
            applies = (peers == self.only) | (a == self.only)
        bad = self.bad[a, peers].copy()
        for k in range(frames):
            u = self.rng.random(peers.size)
            bad = np.where(bad, u >= self.p_leave, u < self.p_enter) & applies
            lost[:, k] = bad
        self.bad[a, peers] = bad
        self.bad[peers, a] = bad
        return lost
