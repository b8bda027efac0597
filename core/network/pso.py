"""Particle swarm optimization (001 §III.B.2, eqs 33–36), vectorized over the swarm.

Each generation evaluates the whole swarm in one call ``fitness(X)`` with X (particles, n),
so the cost is numpy's, not Python's. Update (001 eq 36, with the usual inertia weight ω
that eq 36 sets to 1):

    S ← ω S + l1 h1 (P_u − W) + l2 h2 (P_best − W),   W ← W + S,

h1, h2 ~ U(0, 1) per particle and coordinate; P_u is each particle's best position (eq 34),
P_best the swarm's (eq 35). Velocities are clamped to a fraction of the search box ("it is
necessary to judge the speed", §III.B.2) and positions kept inside it. The defaults are
Clerc and Kennedy's constriction values, ω = 0.7298 and l1 = l2 = 1.49618, which keep the
swarm from diverging; 001 leaves them open (l1, l2 ∈ (0, 2)).

Stopping: the best fitness at or below ``tolerance`` (001's ε), or no relative improvement
of it beyond 1e-9 (relative) for ``stall_generations``, or ``max_generations``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from core.errors import InputError


@dataclass(frozen=True)
class SwarmSettings:
    particles: int = 64
    inertia: float = 0.7298
    cognitive: float = 1.49618  # l1 of 001 eq 36
    social: float = 1.49618  # l2 of 001 eq 36
    max_generations: int = 3000
    tolerance: float = 1e-8
    stall_generations: int = 300
    velocity_limit: float = 0.2  # fraction of the box width per generation

    def __post_init__(self) -> None:
        if self.particles < 2 or self.max_generations < 1 or self.stall_generations < 1:
            raise InputError("A swarm needs at least 2 particles and 1 generation.")
        if not (0 < self.velocity_limit <= 1):
            raise InputError("velocity_limit is a fraction of the search box in (0, 1].")


@dataclass(frozen=True, eq=False)
class SwarmResult:
    """Best position and fitness, generations run, fitness evaluations, the best fitness
    after every generation, and why the swarm stopped."""

    x: np.ndarray
    fitness: float
    generations: int
    evaluations: int
    history: np.ndarray
    stopped: str


def particle_swarm(
    fitness: Callable[[np.ndarray], np.ndarray],
    lower: np.ndarray,
    upper: np.ndarray,
    rng: np.random.Generator,
    *,
    settings: SwarmSettings = SwarmSettings(),
    start: np.ndarray | None = None,
    callback: Callable[[int, float], None] | None = None,
) -> SwarmResult:
    """Minimize ``fitness`` (particles, n) → (particles,) over the box [lower, upper].

    ``start``, if given, is one particle of the first generation (the initial estimate);
    the others are uniform in the box. ``callback(generation, best_fitness)``, if given, is
    called after every generation; it may raise to stop the swarm (the exception propagates).
    """
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    if lower.shape != upper.shape or lower.ndim != 1 or np.any(upper <= lower):
        raise InputError("The search box needs lower < upper in every coordinate.")
    n = lower.size
    width = upper - lower
    v_max = settings.velocity_limit * width
    position = lower + rng.random((settings.particles, n)) * width
    if start is not None:
        position[0] = np.clip(start, lower, upper)
    velocity = (rng.random((settings.particles, n)) * 2 - 1) * v_max
    f = fitness(position)
    personal, personal_f = position.copy(), f.copy()
    best = int(np.argmin(f))
    best_x, best_f = position[best].copy(), float(f[best])
    history = [best_f]
    evaluations = settings.particles
    stopped, last_gain, generation = "max generations", 0, 0
    if best_f <= settings.tolerance:
        return SwarmResult(best_x, best_f, 0, evaluations, np.array(history), "tolerance")
    for generation in range(1, settings.max_generations + 1):
        h1 = rng.random((settings.particles, n))
        h2 = rng.random((settings.particles, n))
        velocity = (
            settings.inertia * velocity
            + settings.cognitive * h1 * (personal - position)
            + settings.social * h2 * (best_x - position)
        )
        velocity = np.clip(velocity, -v_max, v_max)
        position = position + velocity
        outside = (position < lower) | (position > upper)
        position = np.clip(position, lower, upper)
        velocity[outside] = 0.0
        f = fitness(position)
        evaluations += settings.particles
        better = f < personal_f  # eq 34
        personal[better], personal_f[better] = position[better], f[better]
        i = int(np.argmin(personal_f))  # eq 35
        if personal_f[i] < best_f - 1e-9 * abs(best_f):
            last_gain = generation
        if personal_f[i] < best_f:
            best_x, best_f = personal[i].copy(), float(personal_f[i])
        history.append(best_f)
        if callback is not None:
            callback(generation, best_f)
        if best_f <= settings.tolerance:
            stopped = "tolerance"
            break
        if generation - last_gain >= settings.stall_generations:
            stopped = "stalled"
            break
    return SwarmResult(best_x, best_f, generation, evaluations, np.array(history), stopped)
