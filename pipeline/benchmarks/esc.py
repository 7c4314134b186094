"""Extremum seeking controller step time (command + update), target <= 50 us per step.

Baseline in the same run: a per-axis scalar loop in the style of the authors' script (one
Python loop over the six axes per sample, plain floats), fed the same samples; the two must
end on the same theta_hat, so the comparison is between equal computations. Also timed: the
rest of one loop iteration outside the tracker (measured pose -> theta, the safety verdict,
theta -> UR pose), and the two pose conversions alone against scipy's ``Rotation``.

Example::

    estac-bench esc --json
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from estac.control.esc import EscConfig, ExtremumSeekingController
from estac.control.safety import SafetyEnvelope
from estac.core.frames import EULER_SEQUENCE, TaskFrame, invert, transform

TARGET_US = 50.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--steps", type=int, default=20000, help="samples per timing (20000)")
    parser.add_argument("--repeats", type=int, default=5, help="timings; the best is kept (5)")


class AuthorsStyleEsc:
    """The naive reference: the same law, one scalar filter chain per axis in Python."""

    def __init__(self, config: EscConfig) -> None:
        self.b = list(config.b)
        self.w = [2.0 * math.pi * f for f in config.f_hz]
        self.k = list(config.k)
        self.tau_hp = 1.0 / (2.0 * math.pi * config.highpass_cutoff_hz)
        self.tau_lp = 1.0 / (2.0 * math.pi * config.lowpass_cutoff_hz)
        self.warmup_s = config.warmup_s
        self.theta_hat = [0.0] * 6
        self.lp = [0.0] * 6
        self.hp = 0.0
        self.t_prev: float | None = None
        self.t_start = 0.0
        self.l_prev = 0.0

    def command(self, t: float) -> list[float]:
        return [self.theta_hat[i] + self.b[i] * math.sin(self.w[i] * t) for i in range(6)]

    def update(self, t: float, value: float) -> None:
        if self.t_prev is None:
            self.t_prev, self.t_start, self.l_prev = t, t, value
            return
        dt = t - self.t_prev
        self.hp = self.tau_hp / (self.tau_hp + dt) * (self.hp + value - self.l_prev)
        for i in range(6):
            demod = self.hp * math.sin(self.w[i] * t)
            self.lp[i] += dt / (self.tau_lp + dt) * (demod - self.lp[i])
            if t - self.t_start >= self.warmup_s:
                self.theta_hat[i] -= self.k[i] * self.lp[i] * dt
        self.t_prev, self.l_prev = t, value


def _samples(n: int) -> tuple[NDArray, NDArray]:
    rng = np.random.default_rng(0)
    times_s = np.cumsum(1.0 / rng.uniform(9.0, 16.0, n))
    return times_s, rng.normal(0.0, 1e-4, n)


def _best_us_per_step(run: Callable[[], object], steps: int, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        best = min(best, time.perf_counter() - start)
    return best / steps * 1e6


def run(args: argparse.Namespace) -> dict[str, object]:
    if args.steps < 1 or args.repeats < 1:
        raise ValueError("--steps and --repeats must be >= 1")
    config = EscConfig.paper()
    times_s, noise = _samples(args.steps)
    t_list, noise_list = times_s.tolist(), noise.tolist()
    controllers: dict[str, ExtremumSeekingController | AuthorsStyleEsc] = {}

    def ours() -> None:
        esc = controllers["ours"] = ExtremumSeekingController(config)
        for t_s, n in zip(t_list, noise_list, strict=True):
            theta = esc.command(t_s)
            esc.update(t_s, float(theta[1]) + n)

    def authors() -> None:
        esc = controllers["authors"] = AuthorsStyleEsc(config)
        for t_s, n in zip(t_list, noise_list, strict=True):
            theta = esc.command(t_s)
            esc.update(t_s, theta[1] + n)

    ours_us = _best_us_per_step(ours, args.steps, args.repeats)
    authors_us = _best_us_per_step(authors, args.steps, args.repeats)
    difference = np.max(
        np.abs(
            np.asarray(controllers["ours"].theta_hat) - np.asarray(controllers["authors"].theta_hat)
        )
    )
    if not difference < 1e-9:
        raise RuntimeError(f"the two controllers disagree by {difference:g}: not comparable")

    envelope = SafetyEnvelope()
    frame = TaskFrame.from_start_pose(
        np.array([0.5, 0.1, 0.3, 0.0, math.pi, 0.0]), np.array([0, 0, -1.0])
    )
    command = np.full(6, 1e-4)
    measured_pose = frame.tcp_pose(command)
    n_guard = max(1, args.steps // 10)

    def guard() -> None:  # what an iteration adds: measured pose -> theta, verdict, theta -> pose
        for _ in range(n_guard):
            verdict = envelope.check(command, frame.theta(measured_pose), 1.0, 0.05)
            frame.tcp_pose(verdict.theta)

    guard_us = _best_us_per_step(guard, n_guard, args.repeats)

    def scipy_frames() -> None:  # the same two conversions with scipy's Rotation
        T_task_tcp0 = frame.T_task_tcp0
        for _ in range(n_guard):
            T = invert(frame.T_base_task) @ transform(
                Rotation.from_rotvec(measured_pose[3:]).as_matrix(), measured_pose[:3]
            )
            T = T @ invert(T_task_tcp0)
            np.concatenate([T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_euler(EULER_SEQUENCE)])
            T = transform(Rotation.from_euler(EULER_SEQUENCE, command[3:]).as_matrix(), command[:3])
            T = frame.T_base_task @ T @ T_task_tcp0
            np.concatenate([T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_rotvec()])

    def frames_only() -> None:
        for _ in range(n_guard):
            frame.theta(measured_pose)
            frame.tcp_pose(command)

    frames_us = _best_us_per_step(frames_only, n_guard, args.repeats)
    scipy_frames_us = _best_us_per_step(scipy_frames, n_guard, args.repeats)
    return {
        "esc_step_us": ours_us,
        "baseline": "authors-style per-axis scalar loop",
        "baseline_step_us": authors_us,
        "speedup_vs_baseline": authors_us / ours_us,
        "target_us": TARGET_US,
        "meets_target": bool(ours_us <= TARGET_US),
        "safety_and_frames_us_per_iteration": guard_us,
        "frames_us_per_iteration": frames_us,
        "frames_baseline": "scipy Rotation conversions",
        "frames_baseline_us_per_iteration": scipy_frames_us,
        "max_theta_hat_difference": float(difference),
        "steps": args.steps,
    }
