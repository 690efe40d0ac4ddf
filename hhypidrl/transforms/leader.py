"""Leader observation transform (paper §IV-A normalisation)."""
from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.data import Unbounded
from torchrl.envs.transforms import Transform

from ..config import LeaderConfig, WorldConfig
from ..observations import leader_obs_scale


class LeaderObservationNorm(Transform):
    """Divide the 8 raw leader values by the paper's fixed scales.

    ``[x/(2W-1), y/(2H-1), theta/pi, v/v_max, dx/W, dy/H, D/sqrt(W^2+H^2), psi/pi]``. Works in place
    on ``"observation"`` by default; give ``out_keys`` to keep the raw values beside it.
    """

    def __init__(self, world: WorldConfig | None = None, robot: LeaderConfig | None = None,
                 in_keys=("observation",), out_keys=None):
        in_keys = list(in_keys)
        super().__init__(in_keys=in_keys, out_keys=list(out_keys) if out_keys is not None else in_keys)
        self.register_buffer("scale", leader_obs_scale(world or WorldConfig(), robot or LeaderConfig()))

    def _apply_transform(self, obs):
        return obs / self.scale.to(obs)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            src = observation_spec[in_key]
            observation_spec[out_key] = Unbounded(shape=src.shape, dtype=src.dtype, device=src.device)
        return observation_spec
