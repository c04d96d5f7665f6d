"""Delay margins of the law's two feedback loops: how much dead time each tolerates.

Both loops are, near their rest point, an integrator under feedback: the formation term
-beta L (r - F) ([9]) with loop gain k_f = beta lambda_max(L) on the fastest mode of the graph
(DESIGN 2a), and the gradient term alpha N(g) near the target, where g ~ -2 P (r - r*) for the
quadratic signal [4] (the Hessian of J for any other), so its gain is
k_g = 2 alpha lambda_max(P) / threshold under ``saturate`` and 2 alpha lambda_max(P) below the
threshold under ``selective`` and ``never``; under ``always`` (and ``selective`` above its
threshold) the term is a relay, which any dead time turns into an overshoot of about
alpha * tau and a loop that never rests.

A loop of gain k through a first-order velocity lag tau_l, k / (s (1 + tau_l s)), crosses
unit gain at omega_c = sqrt((sqrt(1 + 4 k^2 tau_l^2) - 1) / (2 tau_l^2)) (k without a lag) with
phase margin pi/2 - atan(omega_c tau_l), so it stays stable for every dead time below

    tau_max = (pi/2 - atan(omega_c tau_l)) / omega_c                                     (M1)

(pi / (2 k) without a lag). A distributed loop also hears its neighbours one tick late:
x_{k+1} = x_k - a (x_k - x_{k-1}) with a = beta dt (N - 1) on an all-to-all graph is unstable
for a > 1 (M2).

With delay compensation the predictor removes the dead time it measures; these margins then
bound what it does not: the error of its estimate and whatever the model leaves out. The
compensated law caps the formation gain so that the predictor's own error, measured in
flight (delay.py, P5), stays inside (M1) (P4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.graph import laplacian


def delay_margin(gain: float, lag_s: float = 0.0) -> float:
    """(M1): the largest dead time [s] a loop of gain [1/s] through a lag [s] tolerates
    (infinite for gain 0)."""
    if gain <= 0.0:
        return math.inf
    if lag_s <= 0.0:
        return math.pi / (2.0 * gain)
    t2 = lag_s * lag_s
    w = math.sqrt((math.sqrt(1.0 + 4.0 * gain * gain * t2) - 1.0) / (2.0 * t2))
    return (math.pi / 2.0 - math.atan(w * lag_s)) / w


def formation_gain(beta: float, adjacency: np.ndarray) -> float:
    """k_f = beta lambda_max(L) [1/s] of the formation loop on this graph."""
    lap = laplacian(adjacency)
    if lap.shape[0] < 2:
        return 0.0
    return float(beta * np.linalg.eigvalsh(lap)[-1])


def gradient_gain(alpha: float, curvature: float, normalisation: str, threshold: float) -> float:
    """k_g [1/s] of the gradient loop next to the target; curvature: lambda_max of the negative
    Hessian of J there (2 lambda_max(P) for [4]). ``always`` is a relay: infinite gain."""
    if normalisation == "saturate":
        return alpha * curvature / threshold
    if normalisation in ("selective", "never"):
        return alpha * curvature
    return math.inf


def tick_coefficient(beta: float, dt: float, degree: int) -> float:
    """(M2): a = beta dt deg; the one-tick-late formation loop is unstable for a > 1."""
    return beta * dt * degree


@dataclass(frozen=True)
class DelayMargins:
    """The margins of one configuration, and which gain to lower when one is too small."""

    formation_s: float  # (M1) of the formation loop [s]
    gradient_s: float  # (M1) of the gradient loop next to the target [s] (0: a relay)
    tick_coefficient: float  # (M2) a at the control period
    relay: bool  # the gradient term is a relay near the target (always / selective above)
    compensated: bool  # the predictor removes the dead time it measures
    compensation_reach_s: float  # the largest dead time the predictor can measure [s]
    model_error_s: float  # the predictor's error assumed until it is measured [s]
    alpha: float
    beta: float

    @property
    def uncompensated_s(self) -> float:
        """The smaller margin of the two loops, for the law as printed [s]."""
        return min(self.formation_s, self.gradient_s)

    @property
    def margin_s(self) -> float:
        """The dead time this configuration flies through [s]: the predictor's reach when it
        compensates, else the smaller loop margin."""
        return self.compensation_reach_s if self.compensated else self.uncompensated_s

    def problem(self, latency_s: float) -> str | None:
        """None when ``latency_s`` [s] fits the margin, else what is wrong and which gain to
        lower to what."""
        if self.compensated:
            if latency_s <= self.compensation_reach_s:
                return None
            return (f"latency {latency_s:.3f} s exceeds what delay compensation can measure "
                    f"({self.compensation_reach_s:.3f} s): raise compensation.max_delay_s")
        if latency_s < self.formation_s and latency_s < self.gradient_s:
            return None
        if self.formation_s <= self.gradient_s:
            beta_ok = self.beta * self.formation_s / latency_s
            return (f"latency {latency_s:.3f} s exceeds the formation loop's delay margin "
                    f"{self.formation_s:.3f} s: lower gains.beta below {beta_ok:.3g} "
                    "(or enable compensation)")
        if self.relay and self.gradient_s == 0.0:
            return (f"with normalisation 'always' the gradient term is a relay and any latency "
                    f"({latency_s:.3f} s) makes the swarm overshoot the target: use 'saturate' "
                    "or enable compensation")
        alpha_ok = self.alpha * self.gradient_s / latency_s
        return (f"latency {latency_s:.3f} s exceeds the gradient loop's delay margin "
                f"{self.gradient_s:.3f} s: lower gains.alpha below {alpha_ok:.3g} "
                "(or enable compensation)")

    def lines(self) -> list[str]:
        """A human summary, one fact a line."""
        out = [f"formation loop delay margin {self.formation_s:.3f} s (lower gains.beta to widen it)",
               (f"gradient loop delay margin {self.gradient_s:.3f} s next to the target"
                + (" (a relay above the normalisation threshold: it overshoots by about "
                   "alpha * delay)" if self.relay else "")),
               f"one-tick neighbour delay coefficient beta*dt*(N-1) = {self.tick_coefficient:.3f} "
               f"({'stable' if self.tick_coefficient < 1 else 'UNSTABLE'} below 1)"]
        if self.compensated:
            out.append(f"delay compensation on: the predictor measures and removes dead times up "
                       f"to {self.compensation_reach_s:.2f} s; the margins above bound what it "
                       "does not model")
            if self.model_error_s > 0.0:
                out.append("the formation gain is capped so that its loop stays stable through the "
                           "predictor's own error, measured in flight; until it is, that error is "
                           f"taken as {self.model_error_s:.2f} s (compensation.model_error_s), a "
                           f"cap of {0.5 / self.model_error_s:.1f} /s")
        else:
            out.append("delay compensation off: the law as printed, the margins above are the limit")
        return out


def delay_margins(params, adjacency: np.ndarray, curvature: float, period_s: float,
                  lag_s: float = 0.0) -> DelayMargins:
    """Margins of ``ControlParams`` on a graph (adjacency (N, N)), with the signal's curvature
    at the target, the control period [s] and the airframe's velocity lag [s]."""
    n = adjacency.shape[0]
    kf = formation_gain(params.beta, adjacency)
    kg = gradient_gain(params.alpha, curvature, params.normalisation, params.norm_threshold)
    relay = params.normalisation in ("always", "selective")
    grad = 0.0 if math.isinf(kg) else delay_margin(kg, lag_s)
    comp = params.compensation
    return DelayMargins(
        formation_s=delay_margin(kf, lag_s), gradient_s=grad,
        tick_coefficient=tick_coefficient(params.beta, period_s, max(n - 1, 0)),
        relay=relay, compensated=comp.enabled,
        compensation_reach_s=comp.max_delay_s if comp.enabled else 0.0,
        model_error_s=comp.model_error_s if comp.enabled else 0.0,
        alpha=params.alpha, beta=params.beta)
