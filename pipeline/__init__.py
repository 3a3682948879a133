"""DPI-Mapping: match, fuse and associate dual identities (paper §III).

Depends on numpy, scipy, filterpy and numba only (no PyBullet, torch or ``testbed``).

Roles, one module each: :mod:`~pipeline.pids` (records), :mod:`~pipeline.features` (feature
registry and the per-feature D), :mod:`~pipeline.similarity` (dynamic weights, harmonic-mean
cost), :mod:`~pipeline.bim` and :mod:`~pipeline.assignment` (BIM, baselines, f1/f2),
:mod:`~pipeline.mucm` (polar → Cartesian), :mod:`~pipeline.kalman` (batched CV filter),
:mod:`~pipeline.association` (cosine / Mahalanobis), :mod:`~pipeline.mapper` (the tracker,
composed of :mod:`~pipeline.step_input`, :mod:`~pipeline.tracks`, :mod:`~pipeline.ad_table`,
:mod:`~pipeline.bim_mapping`, :mod:`~pipeline.fusion`, :mod:`~pipeline.spoof_veto`),
:mod:`~pipeline.ec` (the intended-receiver rule and the EC queries' predicates),
:mod:`~testbed.experiments.synthetic_swarm` and
:mod:`~testbed.experiments.mapping_study` (synthetic
swarms and the accuracy table), :mod:`~testbed.experiments.bim_study` (BIM optimality gaps).
"""

from .ad_table import ADTable
from .assignment import Matching, bottleneck, greedy, hungarian, objective
from .association import CosineAssociator, MahalanobisAssociator
from .bim import bim_match
from .ec import IntendedRule, all_of, approaching, behind, within
from .errors import InputError, OutOfOrderError, PipelineError
from .features import FeatureSet
from .kalman import ConstantVelocity, KalmanBank
from .mapper import DPIMapper
from .mapper_config import MapperConfig
from .mucm import convert
from .pids import ADPID, VDPID, ObserverState, PolarMeasurement
from .tracks import Deleter, Initiator, Track, TrackStore

__all__ = [
    "ADPID",
    "VDPID",
    "ADTable",
    "ConstantVelocity",
    "CosineAssociator",
    "DPIMapper",
    "Deleter",
    "FeatureSet",
    "Initiator",
    "InputError",
    "IntendedRule",
    "KalmanBank",
    "MahalanobisAssociator",
    "MapperConfig",
    "Matching",
    "ObserverState",
    "OutOfOrderError",
    "PipelineError",
    "PolarMeasurement",
    "Track",
    "TrackStore",
    "all_of",
    "approaching",
    "behind",
    "bim_match",
    "bottleneck",
    "convert",
    "greedy",
    "hungarian",
    "objective",
    "within",
]
