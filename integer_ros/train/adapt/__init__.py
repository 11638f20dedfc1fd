"""Online self-adaptation, the pure core of the ``adapt`` node (no rclpy).

config.py    the node's schema (AdaptNodeConfig; adapt, schedule, guard, probe, node)
buffer.py    the scan buffer; pairs picked by their gap in seconds
schedule.py  the health-gated curriculum of pair gaps (seconds)
guard.py     the pseudo-label floors an interval must pass
probe.py     the fixed probe set and the pose-free score of a candidate
history.py   the run's score history (scores.json, scores.csv)
rotation.py  adapt-<step>.pt files: naming, newest first, keep the last K
adapter.py   the Adapter that ties them together
settings.py  settings for a new sensor derived from a bag
"""

from integer_ros.train.adapt.adapter import (
                                             ADAPT_STREAM,
                                             Adapter,
                                             IntervalOutcome,
                                             apply_torch_settings,
)
from integer_ros.train.adapt.buffer import (
                                             BufferedScan,
                                             ScanBuffer,
                                             ScanPick,
                                             split_segments,
                                             thin_scan,
)
from integer_ros.train.adapt.config import (
                                             AdaptNodeConfig,
                                             AdaptNodeSection,
                                             AdaptSection,
                                             GuardConfig,
                                             ProbeConfig,
                                             ScheduleConfig,
                                             load_adapt_config,
)
from integer_ros.train.adapt.guard import Verdict, gap_bucket, inliers_by_gap, judge
from integer_ros.train.adapt.history import HISTORY_CSV, HISTORY_JSON, IntervalRecord, ScoreHistory
from integer_ros.train.adapt.probe import (
                                             PROBE_FILE,
                                             ProbePair,
                                             ProbeScore,
                                             load_probe,
                                             probe_gaps,
                                             save_probe,
                                             score_model,
                                             select_probe,
)
from integer_ros.train.adapt.rotation import PREFIX, SUFFIX, CheckpointRotation
from integer_ros.train.adapt.schedule import GapSchedule, Health, interval_health

__all__ = [
    "ADAPT_STREAM", "Adapter", "IntervalOutcome", "apply_torch_settings", "BufferedScan",
    "ScanBuffer", "ScanPick", "split_segments", "thin_scan", "AdaptNodeConfig",
    "AdaptNodeSection", "AdaptSection", "GuardConfig", "ProbeConfig", "ScheduleConfig",
    "load_adapt_config", "Verdict", "gap_bucket", "inliers_by_gap", "judge", "HISTORY_CSV",
    "HISTORY_JSON", "IntervalRecord", "ScoreHistory", "PROBE_FILE", "ProbePair", "ProbeScore",
    "load_probe", "probe_gaps", "save_probe", "score_model", "select_probe", "PREFIX",
    "SUFFIX", "CheckpointRotation", "GapSchedule", "Health", "interval_health",
]
