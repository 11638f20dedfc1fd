"""``registration.method: auto``: the learned path, and the classical one when it is weak.

The learned student registers first.  Its result is judged without any pose: enough
above-ground overlap of its keypoints (``auto_min_overlap``, overlap.py), a scene that
constrains every direction (``min_constraint_ratio``, degeneracy.py) and a floor of
SC2-PCR inliers (``auto_min_inliers``; not ``min_inliers``, the bar of ``converged``: on
the validation sets a wrong learned pose never overlaps 0.5, while right ones of
hand-held and robot pairs at the node's 0.5 m grid keep as few as 5 inliers).  Only a weak result also runs FPFH + SC2-PCR;
both poses are then scored by the same above-ground overlap: of the keypoints on the
command line (``auto_score_voxel: 0``), of the scans' points at ``auto_score_voxel`` in
the node (a finer score than the keypoints' for its coarse student: in clutter a pose
turned tens of degrees still lands most keypoints near some surface).  The FPFH pose
replaces the learned one only with ``auto_switch_margin`` more overlap (or an equal
overlap when only FPFH converged) and, by the points with ``auto_confirm_keypoints``, a
larger keypoint overlap too (far car pairs: a wrong FPFH pose can land more of the
points, not more of the keypoints).
So a confident learned pair costs one overlap score more than ``learned``, and a weak
one the FPFH description and matching.

Pure numpy; the Registrator supplies the results and the score.
"""

from __future__ import annotations

from integer_ros.config import RegistrationConfig


def is_weak(result, cfg: RegistrationConfig) -> bool:
    """Whether a learned result needs the FPFH path too (``result.overlap`` is set)."""
    return (not result.constrained or result.num_inliers < cfg.auto_min_inliers
            or not result.overlap >= cfg.auto_min_overlap)  # NaN overlap: weak


CHOICES = ("points", "points+keypoints", "keypoints")  # how a weak pair's poses are compared


def choice_of(cfg: RegistrationConfig) -> str:
    """The choice ``cfg`` makes: by the points at ``auto_score_voxel`` (confirmed by the
    keypoints with ``auto_confirm_keypoints``), or by the keypoints where that is 0."""
    if cfg.auto_score_voxel <= 0:
        return "keypoints"
    return "points+keypoints" if cfg.auto_confirm_keypoints else "points"


def _check_choice(choice: str) -> None:
    if choice not in CHOICES:
        raise ValueError(f"choice '{choice}': use one of {', '.join(CHOICES)}")


def fpfh_wins(learned, fpfh, margin: float, choice: str = "points") -> bool:
    """Whether the FPFH result replaces the learned one by ``choice`` (one of CHOICES):
    "points" compares their ``choice_overlap``, "keypoints" their ``overlap`` (as
    ``auto_score_voxel: 0`` does), "points+keypoints" the points with FPFH's keypoint
    ``overlap`` larger too."""
    _check_choice(choice)
    if choice == "points+keypoints" and not fpfh.overlap > learned.overlap:
        return False
    lo, fo = ((learned.overlap, fpfh.overlap) if choice == "keypoints"
              else (learned.choice_overlap, fpfh.choice_overlap))
    if fo > lo + margin:
        return True
    return abs(fo - lo) <= margin and fpfh.converged and not learned.converged


def keeps_fpfh(learned, fpfh, cfg: RegistrationConfig, choice: str | None = None) -> bool:
    """auto's decision from both results: FPFH's pose where the learned one is weak and
    FPFH's wins by ``choice`` (one of CHOICES; None: ``cfg``'s), to replay other
    thresholds and choices on results already made."""
    choice = choice_of(cfg) if choice is None else choice
    _check_choice(choice)
    return is_weak(learned, cfg) and fpfh_wins(learned, fpfh, cfg.auto_switch_margin, choice)
