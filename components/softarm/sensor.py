"""Position sensor: y = q + white noise (MODEL.md "Measurement noise").

One Gaussian sample per actuator per sampling instant (held between samples), drawn from a
PCG64 generator seeded with ``seed``: the same seed gives bit-identical runs, and a zero
standard deviation passes q through exactly (no generator call changes y).
"""

from __future__ import annotations

import numpy as np

from .bounds import BOUNDS

#: the noise generator's seed unless one is given (the studies' and the README's)
DEFAULT_SEED = 1


class NoisySensor:
    """Args: std (m, per actuator, per sample, >= 0; default 1e-4 per MODEL.md); seed
    (default :data:`DEFAULT_SEED`); actuators: how many (3n for n sections). The samples
    are drawn actuator by actuator from one generator: the first three actuators of a
    longer arm see other samples than a one-section arm with the same seed."""

    def __init__(self, std=1e-4, seed: int = DEFAULT_SEED, actuators: int = 3) -> None:
        BOUNDS["noise_std"].check("noise_std", std)  # as given: a number or per actuator
        self.actuators = int(actuators)
        std = np.array(np.broadcast_to(np.asarray(std, float), (self.actuators,)))
        BOUNDS["seed"].check("seed", int(seed))
        self.std = std
        self.seed = int(seed)
        self._rng = np.random.Generator(np.random.PCG64(self.seed))
        self.noise = self._draw()
        self._rng_state = None  # the generator's state dict while it is unchanged
        self._ahead: np.ndarray | None = None  # draws_ahead's block while it is unchanged

    def _draw(self) -> np.ndarray:
        return self.std * self._rng.standard_normal(self.actuators)

    def measure(self, q) -> np.ndarray:
        """The measurement at the current sample, m."""
        return np.asarray(q, float) + self.noise

    def advance(self) -> None:
        """Move to the next sample (draws the next noise vector)."""
        self.noise = self._draw()
        self._rng_state = self._ahead = None

    def draws_ahead(self, samples: int) -> np.ndarray:
        """The next ``samples`` noise vectors (m), as ``advance`` would draw them, from a copy
        of the generator: this one does not move. Kept until the generator moves (the FMU
        asks at every call its Python serves); callers must not change it."""
        if self._ahead is None or len(self._ahead) != samples:
            rng = np.random.Generator(np.random.PCG64())
            rng.bit_generator.state = self._rng.bit_generator.state
            self._ahead = self.std * rng.standard_normal((samples, self.actuators))
        return self._ahead

    def skip(self, samples: int, noise) -> None:
        """Move the generator past ``samples`` draws of ``advance`` (numpy fills arrays in
        order: one draw of N k values leaves it where k draws of N do), the last of which
        gave ``noise`` (m)."""
        if samples > 0:
            self._rng.standard_normal(self.actuators * samples)
            self._rng_state = self._ahead = None
        self.noise = np.array(noise, float)

    def state(self) -> dict:
        """The generator's state and the current noise (m). The FMU asks for it before and
        after every step (to restore it on failure, to check it): numpy builds the
        generator's dict afresh at each request, so it is kept until the generator moves
        (callers copy it: BlockSlave freezes what it keeps)."""
        if self._rng_state is None:
            self._rng_state = self._rng.bit_generator.state
        return {"rng": self._rng_state, "noise": self.noise.copy()}

    def set_state(self, state: dict) -> None:
        self._rng.bit_generator.state = state["rng"]
        self._rng_state = self._ahead = None
        self.noise = np.array(state["noise"], float)
