"""Four-stage training of ViHOPE and the baselines (see :mod:`vihope.train.stages`)."""

from vihope.train.config import PRESETS, TrainConfig, preset
from vihope.train.stages import Stage, plan_stages
from vihope.train.trainer import Trainer

__all__ = ["PRESETS", "TrainConfig", "preset", "Stage", "plan_stages", "Trainer"]
