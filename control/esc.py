"""Extremum seeking control: the sinusoidal wiggle that descends the insertion objective.

theta(t) = theta_hat + b sin(2 pi f t); the measured objective is high-passed, demodulated
with sin(2 pi f t), low-passed, and integrated: theta_hat -= k * LP * dt (forward Euler).
The filters are first order, discretised on the measured dt of each sample (the authors'
form, docs/architecture.md), so irregular tactile frame intervals and dropped frames need nothing
special. theta is the tip pose in the task frame (``estac.core.frames``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

N_AXES = 6
AXES = ("x", "y", "z", "alpha", "beta", "gamma")

_PAPER_ROTATION_DITHER_RAD = 3.0 * math.pi / 800.0  # 0.675 deg


def _axis_vector(name: str, value: tuple[float, ...], positive: bool) -> NDArray:
    array = np.asarray(value, dtype=float)
    if array.shape != (N_AXES,):
        raise ValueError(f"{name} must have {N_AXES} entries (x, y, z, alpha, beta, gamma)")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {value}")
    if positive and np.any(array <= 0.0):
        raise ValueError(f"{name} must be > 0 on every axis, got {value}")
    return array


@dataclass(frozen=True)
class EscConfig:
    """Extremum seeking parameters; translations in m, angles in rad, per axis of theta."""

    dither_amplitude: tuple[float, ...]  # b: m for x, y, z; rad for alpha, beta, gamma
    dither_frequency_hz: tuple[float, ...]  # f: distinct per axis so demodulation separates them
    gain: tuple[float, ...]  # k: theta_hat rate per unit of low-passed demodulated objective
    highpass_cutoff_hz: float = 0.7
    lowpass_cutoff_hz: float = 1.59
    strain_weight_m_per_px: float = 0.0005  # lambda in L = L_insertion + lambda * L_strain
    warmup_s: float = 2.0  # gains held at 0 while the filters settle
    b: NDArray = field(init=False, repr=False, compare=False)
    f_hz: NDArray = field(init=False, repr=False, compare=False)
    k: NDArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "b", _axis_vector("dither_amplitude", self.dither_amplitude, True))
        object.__setattr__(
            self, "f_hz", _axis_vector("dither_frequency_hz", self.dither_frequency_hz, True)
        )
        object.__setattr__(self, "k", _axis_vector("gain", self.gain, False))
        for name in ("highpass_cutoff_hz", "lowpass_cutoff_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a finite frequency > 0, got {value}")
        if not (math.isfinite(self.strain_weight_m_per_px) and self.strain_weight_m_per_px >= 0):
            raise ValueError(
                f"strain_weight_m_per_px must be finite and >= 0, got {self.strain_weight_m_per_px}"
            )
        if not (math.isfinite(self.warmup_s) and self.warmup_s >= 0.0):
            raise ValueError(f"warmup_s must be finite and >= 0, got {self.warmup_s}")

    @classmethod
    def paper(cls) -> EscConfig:
        """The values of the paper, with the authors' axis assignment (y is the insertion)."""
        rot = _PAPER_ROTATION_DITHER_RAD
        return cls(
            dither_amplitude=(0.0002, 0.0005, 0.0002, rot, rot, rot),
            dither_frequency_hz=(0.9, 0.7, 0.83, 1.05, 1.0, 0.95),
            gain=(0.7, 1.1, 0.7, 10.0, 10.0, 10.0),
        )


def highpass_step(y_prev: float, u: float, u_prev: float, dt_s: float, tau_s: float) -> float:
    """First-order high-pass, one sample: y_k = a (y_{k-1} + u_k - u_{k-1}), a = tau/(tau+dt)."""
    return tau_s / (tau_s + dt_s) * (y_prev + u - u_prev)


def lowpass_step(y_prev: NDArray, u: NDArray, dt_s: float, tau_s: float) -> NDArray:
    """First-order low-pass, one sample: y_k = y_{k-1} + c (u_k - y_{k-1}), c = dt/(tau+dt)."""
    return y_prev + dt_s / (tau_s + dt_s) * (u - y_prev)


@dataclass(frozen=True)
class EscState:
    """A copy of the controller's state after the last sample (for recording and plots)."""

    theta_hat: NDArray  # (6,)
    highpass: float  # high-passed objective
    lowpass: NDArray  # (6,) low-passed demodulated objective (the gradient estimate * b / 2)


class ExtremumSeekingController:
    """ESC on the samples it is fed; pure: no clock, no I/O, time is an argument."""

    def __init__(self, config: EscConfig, theta0: NDArray | None = None) -> None:
        self.config = config
        theta0 = np.zeros(N_AXES) if theta0 is None else np.asarray(theta0, dtype=float)
        if theta0.shape != (N_AXES,) or not np.all(np.isfinite(theta0)):
            raise ValueError(f"theta0 must be a finite ({N_AXES},) array")
        self._theta_hat = theta0.copy()
        self._omega = 2.0 * math.pi * config.f_hz
        self._tau_hp_s = 1.0 / (2.0 * math.pi * config.highpass_cutoff_hz)
        self._tau_lp_s = 1.0 / (2.0 * math.pi * config.lowpass_cutoff_hz)
        self._highpass = 0.0
        self._lowpass = np.zeros(N_AXES)
        self._t_prev_s: float | None = None
        self._objective_prev = 0.0
        self._t_start_s = 0.0

    @property
    def theta_hat(self) -> NDArray:
        return self._theta_hat.copy()

    @property
    def state(self) -> EscState:
        return EscState(self._theta_hat.copy(), self._highpass, self._lowpass.copy())

    def command(self, t_s: float) -> NDArray:
        """The modulated parameters theta(t_s) = theta_hat + b sin(2 pi f t_s); no state change."""
        return self._theta_hat + self.config.b * np.sin(self._omega * t_s)

    def clip(self, lower: NDArray, upper: NDArray) -> None:
        """Keep theta_hat within [lower, upper] (6,) each: projected gradient ascent. An
        estimate the gradient pushes against a bound stays on it, rather than winding up
        beyond it and taking as long to come back."""
        np.clip(self._theta_hat, lower, upper, out=self._theta_hat)

    def shift(self, delta: NDArray) -> None:
        """Move theta_hat by ``delta`` (6,), outside the gradient step (esc-adaptive's feed
        and back-off, ``estac.control.adaptive``); the filters are left as they are."""
        delta = np.asarray(delta, dtype=float)
        if delta.shape != (N_AXES,) or not np.all(np.isfinite(delta)):
            raise ValueError(f"delta must be a finite ({N_AXES},) array")
        self._theta_hat += delta

    def update(self, t_s: float, objective: float) -> NDArray:
        """Feed the objective measured after the command for ``t_s``; returns theta_hat.

        The first sample only initialises the filters (zero high-pass output, so no kick).
        Times must increase; the objective must be finite.
        """
        if not math.isfinite(objective):
            raise ValueError(f"objective must be finite, got {objective}")
        if self._t_prev_s is None:
            self._t_prev_s = t_s
            self._t_start_s = t_s
            self._objective_prev = objective
            return self._theta_hat.copy()
        dt_s = t_s - self._t_prev_s
        if not dt_s > 0.0:
            raise ValueError(f"t_s must increase: {t_s} after {self._t_prev_s}")
        self._highpass = highpass_step(
            self._highpass, objective, self._objective_prev, dt_s, self._tau_hp_s
        )
        demodulated = self._highpass * np.sin(self._omega * t_s)
        self._lowpass = lowpass_step(self._lowpass, demodulated, dt_s, self._tau_lp_s)
        if t_s - self._t_start_s >= self.config.warmup_s:
            self._theta_hat -= self.config.k * self._lowpass * dt_s
        self._t_prev_s = t_s
        self._objective_prev = objective
        return self._theta_hat.copy()
