"""Stage 2 of training, shared by `integer-ros train` and the adapt node.

:class:`TeacherStudentStep` (stage 2) holds the student, the EMA teacher, the optimizer
and the learning-rate schedule; ``step(pairs)`` runs for one mini-batch of real pairs:

  1. teacher features on the dense views (eval mode, no grad);
  2. FGCM pass 1: FGC with the teacher on sampled keypoints;
  3. PBSA: a batch-specific copy phi of the teacher pushes pass 1's hard samples away
     from A+; FGCM pass 2: FGC with phi gives C+, A+, A- and the pose T;
  4. labels: n_c dense pairs (C+ subsampled / topped up by NN under T) and the sparse
     views' pairs C^ (NN under T within 2 m);
  5. the student learns with ABCont on the dense view + lambda_1 x on the sparse (MDS),
     each of its scans optionally turned on its own (``rotation``, turn.py);
  6. the teacher follows the student by EMA.

Randomness is a pure function of ``(seed, step)``, so a resumed run repeats an
uninterrupted one.  Ground-truth poses are read only in :func:`_tir`, after the labels.
Under torchrun the batch is this rank's slice of the global batch; the lines marked
``DDP`` keep every rank's student, teacher and phi identical (docs/DISTRIBUTED.md).
"""

from __future__ import annotations

import copy
import time
from dataclasses import replace

import numpy as np
import torch
from torch import nn

from integer_ros.config import ModelConfig, resolve_device
from integer_ros.registration.preprocess import voxel_downsample
from integer_ros.train import distributed, motion_gate, turn
from integer_ros.train.config import TrainConfig
from integer_ros.train.data import ScanPair
from integer_ros.train.fgc import FGCResult, dense_labels, mine, residuals, sparse_labels
from integer_ros.train.losses import anchor_corr_loss, hardest_contrastive
from integer_ros.train.optim import (
    NAN,
    Optimised,
    StepStats,
    build_model,
    choice,
    ema_update,
    prepare,
    sample,
)
from integer_ros.train.pbsa import PassInput, adapt_teacher

TS_STREAM = 12  # rng stream of stage-2 steps (data.py draws pairs from stream 2)
__all__ = ["ScanPair", "StepStats", "TeacherStudentStep", "build_model", "ema_update"]


class TeacherStudentStep(Optimised):
    """Stage 2: student, EMA teacher, optimizer and schedule; one ``step`` per batch.

    The offline trainer and the adapt node both drive this object: build it with
    :meth:`from_model` (or directly), call :meth:`step` with real pairs, save
    :meth:`state_dict` into checkpoints and restore it with :meth:`load_state_dict`.

    Args:
        cfg: the training config.
        student: the network that learns (its weights are what gets shipped).
        teacher: the EMA teacher (a separate module of the same architecture).
        device: where both run.
        total_steps: stage length for the lr schedule; 0 = constant lr (online).
    """

    def __init__(self, cfg: TrainConfig, student: nn.Module, teacher: nn.Module,
                 device: torch.device, total_steps: int | None = None) -> None:
        super().__init__(student, cfg.teacher_student.optim,
                         cfg.teacher_student.steps if total_steps is None else total_steps)
        self.cfg, self.student, self.teacher, self.device = cfg, student, teacher, device
        self.model_cfg: ModelConfig = cfg.model  # what built the student (saved with it)
        self.teacher.requires_grad_(False)
        self.teacher.eval()

    @classmethod
    def from_model(cls, cfg: TrainConfig, model: nn.Module, device: torch.device | None = None,
                   total_steps: int | None = None) -> "TeacherStudentStep":
        """Student and teacher both start as copies of ``model`` (e.g. shipped weights)."""
        dev = torch.device(device) if device is not None else resolve_device(cfg.model.device)
        model = model.to(dev)
        return cls(cfg, copy.deepcopy(model), copy.deepcopy(model), dev, total_steps)

    # ------------------------------------------------------------------ the step
    def step(self, pairs: list[ScanPair], gap: int = 0) -> StepStats:
        """One teacher-student update on a mini-batch of real pairs.

        Args:
            pairs: raw scans (preprocessed here); ``T_target_source`` is read only for tIR.
            gap: the frame gap of the pairs, for the log.
        """
        t0 = time.perf_counter()
        c = self.cfg
        # one stream for the batch; DDP: one per pair of the global batch
        rngs, gens = distributed.step_streams(c.seed, TS_STREAM, self.step_count, len(pairs))
        dense = [(prepare(p.source, c, r), prepare(p.target, c, r))
                 for p, r in zip(pairs, rngs)]
        # 1-2. teacher features and FGCM pass 1 (+ the motion gate's probe poses)
        kps, inputs, raw1, probes = self._teacher_pass(dense, pairs, rngs, gens)
        pass1, refused = self._gate(pairs, raw1, probes)
        # 3. PBSA -> phi, FGCM pass 2 (the labelling pass), gated again on its own pose
        pass2, loss_pbsa, n_hard = pass1, NAN, 0
        if c.pbsa.enabled:
            pass2, loss_pbsa, n_hard = self._adapted_pass(dense, kps, inputs, pass1, gens)
            if pass2 is not pass1:
                pass2, refused2 = self._gate(pairs, pass2, probes)
                refused = [a or b for a, b in zip(refused, refused2)]
        # 4. n_c dense labels per pair (keypoint rows)
        labels = []
        for k, res in enumerate(pass2):
            rows = torch.stack([inputs[k].sample_p[res.inliers[:, 0]],
                                inputs[k].sample_q[res.inliers[:, 1]]], 1)
            labels.append(dense_labels(rows, kps[2 * k], kps[2 * k + 1], res.T_target_source,
                                       c.fgc, gens[k]))
        # 5. student update (ABCont + MDS), 6. EMA teacher
        parts = self._student_update(dense, kps, labels, pass2, gens)
        lr = self._apply(self.student, parts["loss"])
        ema_update(self.teacher, self.student, c.teacher_student.ema_momentum)
        stats = StepStats(
            "ts", self.step_count, lr, float(parts["loss"].detach()), loss_reg=parts["reg"],
            loss_corr=parts["corr"], loss_sparse=parts["sparse"], loss_pbsa=loss_pbsa,
            num_labels=float(np.mean([len(x) for x in labels])),
            num_sparse_labels=parts["num_sparse"],
            labelled=float(np.mean([len(x) > 0 for x in labels])),
            gated=float(np.mean(refused)),
            teacher_inliers=float(np.mean([len(r.inliers) for r in pass2])),
            teacher_inliers_pass1=float(np.mean([len(r.inliers) for r in raw1])),  # ungated
            hard_samples=n_hard / len(pairs),
            tir=_tir(pairs, kps, labels, c.log.tir_threshold),
            fgc_iters_pass1=float(np.mean([r.iterations for r in raw1])),
            fgc_iters_pass2=float(np.mean([r.iterations for r in pass2])),
            fgc_time_pass1=float(sum(r.seconds for r in raw1)),
            fgc_time_pass2=float(sum(r.seconds for r in pass2)) if pass2 is not pass1 else NAN,
            gap=gap, pair_gap=float(np.mean([p.gap for p in pairs])) if all(
                p.gap for p in pairs) else NAN, seconds=time.perf_counter() - t0)
        stats = distributed.reduce_stats(stats)  # DDP: the global batch's statistics
        self.step_count += 1
        return stats

    def _apply(self, model: nn.Module, loss: torch.Tensor) -> float:
        if distributed.active():  # DDP: gradients and BN statistics averaged over ranks
            return distributed.apply_step(self, model, loss)
        return super()._apply(model, loss)

    def _teacher_pass(self, dense, pairs, rngs, gens):
        """Teacher features of the dense views, FGC samples, FGCM pass 1, and per pair the
        motion gate's probe: the teacher's pose for (source, probe), or None (no gate)."""
        from integer_ros.model.backbone import forward_points

        c, dev = self.cfg, self.device
        probed = [k for k, p in enumerate(pairs)
                  if p.probe is not None and motion_gate.needs_probe(p.gap, c.motion_gate)]
        probes = [prepare(pairs[k].probe, c, rngs[k]) for k in probed]
        with torch.no_grad():
            out = forward_points(self.teacher, [x for d in dense for x in d] + probes,
                                 c.data.voxel_size, dev)
        kps = [torch.from_numpy(kp).to(dev) for kp, _ in out[:2 * len(dense)]]
        inputs = [PassInput(dense[k], sample(len(kps[2 * k]), c.fgc.num_samples, gens[k], dev),
                            sample(len(kps[2 * k + 1]), c.fgc.num_samples, gens[k], dev))
                  for k in range(len(dense))]
        pass1 = self._fgc(inputs, kps, [f for _, f in out[:2 * len(dense)]])
        poses: list[torch.Tensor | None] = [None] * len(dense)
        for n, k in enumerate(probed):
            poses[k] = self._probe_pose(kps[2 * k], out[2 * k][1], inputs[k],
                                        out[2 * len(dense) + n], gens[k])
        return kps, inputs, pass1, poses

    def _probe_pose(self, kp_src, f_src, inp, probe_out, gen) -> torch.Tensor | None:
        """The teacher's pose of (source, probe): one SC2-PCR on its matches; None when it
        has too few inliers to be trusted."""
        c, dev = self.cfg, self.device
        kp_probe = torch.from_numpy(probe_out[0]).to(dev)
        rows = sample(len(kp_probe), c.fgc.num_samples, gen, dev)
        est = mine(kp_src[inp.sample_p], kp_probe[rows], f_src[inp.sample_p],
                   probe_out[1][rows], replace(c.fgc, enabled=False), c.sc2pcr,
                   c.matching.mode)
        return est.T_target_source if len(est.inliers) >= c.fgc.min_inliers else None

    def _gate(self, pairs, results: list[FGCResult], probes: list[torch.Tensor | None]
              ) -> tuple[list[FGCResult], list[bool]]:
        """The motion gate on one pass: a gated pair (``needs_probe``) keeps its result only
        when its probe pose exists and agrees; a gated pair without a probe (evicted from
        the adapt node's buffer) is refused too.  Returns the results and who was refused."""
        g = self.cfg.motion_gate
        refused = [motion_gate.needs_probe(p.gap, g) and (
            T is None or not motion_gate.consistent(r.T_target_source, T, p.gap, p.probe_gap, g))
            for p, r, T in zip(pairs, results, probes)]
        if not any(refused):
            return results, refused
        return [motion_gate.refuse(r) if no else r for r, no in zip(results, refused)], refused

    def _adapted_pass(self, dense, kps, inputs, pass1, gens):
        """PBSA on a transient copy phi of the teacher, then FGCM pass 2 with phi."""
        from integer_ros.model.backbone import forward_points

        c = self.cfg
        phi, loss, n_hard = adapt_teacher(self.teacher, inputs, pass1, c.pbsa,
                                          c.data.voxel_size, self.device, gens,
                                          c.fgc.min_inliers)
        if phi is self.teacher:  # nothing to adapt on: pass 1 stands
            return pass1, loss, n_hard
        with torch.no_grad():
            out = forward_points(phi, [x for d in dense for x in d], c.data.voxel_size,
                                 self.device)
        return self._fgc(inputs, kps, [f for _, f in out]), loss, n_hard

    def _fgc(self, inputs: list[PassInput], kps: list[torch.Tensor],
             feats: list[torch.Tensor]) -> list[FGCResult]:
        """One FGCM pass over the batch (features of the pass's network)."""
        c = self.cfg
        out = []
        for k, inp in enumerate(inputs):
            out.append(mine(kps[2 * k][inp.sample_p], kps[2 * k + 1][inp.sample_q],
                            feats[2 * k][inp.sample_p], feats[2 * k + 1][inp.sample_q],
                            c.fgc, c.sc2pcr, c.matching.mode))
        return out

    def _student_update(self, dense, kps, labels, results, gens) -> dict:
        """The student's loss: ABCont on the dense views + lambda_1 ABCont on the sparse.

        With ``rotation`` each of the student's scans is turned on its own (turn.py); its
        labels and pose follow the turn exactly."""
        c, dev = self.cfg, self.device
        n = len(dense)
        turns = [turn.draw_pair(g, c.rotation) if c.rotation.teacher_student else None
                 for g in gens]
        outs, rows = self._student_forward(dense, kps, turns)
        total, reg_sum, corr_sum, sparse_sum, n_sparse = 0.0, 0.0, 0.0, 0.0, 0
        for k, res in enumerate(results):
            f_p, f_q = outs[2 * k][1], outs[2 * k + 1][1]
            kp_p, kp_q, lab_k = kps[2 * k], kps[2 * k + 1], labels[k]
            if turns[k] is not None:  # the student's own points of the turned scans
                kp_p = torch.from_numpy(outs[2 * k][0]).to(dev)
                kp_q = torch.from_numpy(outs[2 * k + 1][0]).to(dev)
                lab_k = turn.follow_labels(labels[k], rows[2 * k], rows[2 * k + 1])
                res = replace(res, T_target_source=turn.rotated_pose(res.T_target_source,
                                                                     *turns[k]))
            reg, corr = self._abcont(f_p, f_q, kp_p, kp_q, lab_k, res, gens[k])
            term = reg + c.abcont.lambda_corr * corr
            reg_sum, corr_sum = reg_sum + float(reg.detach()), corr_sum + float(corr.detach())
            if c.mds.enabled:
                (sk_p, sf_p), (sk_q, sf_q) = outs[2 * (n + k)], outs[2 * (n + k) + 1]
                sk_p, sk_q = torch.from_numpy(sk_p).to(dev), torch.from_numpy(sk_q).to(dev)
                lab = (sparse_labels(sk_p, sk_q, res.T_target_source, c.fgc, gens[k])
                       if len(labels[k]) else torch.zeros(0, 2, dtype=torch.int64, device=dev))
                s_reg, s_corr = self._abcont(sf_p, sf_q, sk_p, sk_q, lab, res, gens[k])
                s_term = s_reg + c.abcont.lambda_corr * s_corr
                term = term + c.mds.lambda_sparse * s_term
                sparse_sum, n_sparse = sparse_sum + float(s_term.detach()), n_sparse + len(lab)
            total = total + term
        return {"loss": total / n, "reg": reg_sum / n, "corr": corr_sum / n,
                "sparse": sparse_sum / n if c.mds.enabled else NAN,
                "num_sparse": n_sparse / n if c.mds.enabled else NAN}

    def _student_forward(self, dense, kps, turns):
        """The student's features of every view, and per dense view of a turned pair the
        student row of each teacher keypoint (turn.teacher_rows; None when unturned)."""
        from integer_ros.model.backbone import forward_voxels
        from integer_ros.model.sparse.tensor import from_points

        c, n = self.cfg, len(dense)
        clouds = []
        for d, kp_pair, T in zip(dense, zip(kps[0::2], kps[1::2]), turns):
            clouds += list(d) if T is None else [
                turn.student_cloud(kp.cpu().numpy(), x, R) for kp, x, R in zip(kp_pair, d, T)]
        if c.mds.enabled:
            clouds += [voxel_downsample(x, c.mds.voxel_size)[0] for x in clouds[:2 * n]]
        self.student.train()
        batch = from_points(clouds, c.data.voxel_size, self.device, self.student.in_channels)
        outs = forward_voxels(self.student, batch)
        if any(len(outs[i][0]) != len(kps[i]) for i in range(2 * n) if turns[i // 2] is None):
            raise RuntimeError("student and teacher voxelised a cloud differently")
        rows = [None if turns[i // 2] is None
                else turn.teacher_rows(batch.point_index[i], len(kps[i])) for i in range(2 * n)]
        return outs, rows

    def _abcont(self, f_p, f_q, kp_p, kp_q, labels, res: FGCResult, gen):
        """(L_reg, L_corr) of one view; L_corr is 0 when ABCont is off or has no anchors."""
        c = self.cfg
        reg = hardest_contrastive(f_p, f_q, labels, c.loss, gen).total
        zero = f_p.sum() * 0.0
        if not c.abcont.enabled or len(labels) == 0:  # no trusted pose: no anchors either
            return reg, zero
        from integer_ros.registration.matching import match_features

        rows_p = sample(len(kp_p), c.fgc.num_samples, gen, kp_p.device)
        rows_q = sample(len(kp_q), c.fgc.num_samples, gen, kp_q.device)
        with torch.no_grad():
            i, j, _ = match_features(f_p[rows_p], f_q[rows_q], mode=c.matching.mode)
        matches = torch.stack([rows_p[i], rows_q[j]], 1)  # the student's own matches
        good = residuals(kp_p, kp_q, matches, res.T_target_source) < c.abcont.inlier_threshold
        pos, neg = torch.cat([labels, matches[good]]), matches[~good]
        pos = pos[choice(len(pos), c.abcont.num_pos, gen, pos.device)]
        neg = neg[choice(len(neg), c.abcont.num_neg, gen, neg.device)]
        corr = anchor_corr_loss(f_p[pos[:, 0]] - f_q[pos[:, 1]], f_p[neg[:, 0]] - f_q[neg[:, 1]],
                                res.a_pos, res.a_neg, c.abcont.temperature)
        return reg, corr

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        return {"student": self.student.state_dict(), "teacher": self.teacher.state_dict(),
                "optimizer": self.optimizer.state_dict(), "step": self.step_count}

    def save(self, path, extra: dict | None = None, global_step: int | None = None):
        """Atomic checkpoint: the student's weights (what the Registrator loads) plus the
        teacher, optimizer and step in ``extra`` (what :meth:`resume` restores)."""
        from integer_ros.config import to_dict
        from integer_ros.model.checkpoint import save_checkpoint

        info = {"stage": "ts", "stage_step": self.step_count, "seed": self.cfg.seed,
                "teacher": self.teacher.state_dict(), "torch_rng": torch.get_rng_state(),
                **(extra or {})}
        return save_checkpoint(path, self.student, self.model_cfg,
                               to_dict(self.cfg), info, self.optimizer.state_dict(),
                               self.step_count if global_step is None else global_step)

    @classmethod
    def resume(cls, path, cfg: TrainConfig, device: torch.device | None = None,
               total_steps: int | None = None) -> "TeacherStudentStep":
        """Continue from a checkpoint written by :meth:`save`, or start from any model
        checkpoint (e.g. the shipped weights: teacher = student, fresh optimizer).

        The architecture comes from the checkpoint, not from ``cfg.model``.
        """
        from integer_ros.model.checkpoint import load_checkpoint, model_from_checkpoint

        dev = torch.device(device) if device is not None else resolve_device(cfg.model.device)
        model, meta = model_from_checkpoint(path, dev)
        state = load_checkpoint(path, dev)
        ts = cls.from_model(cfg, model, dev, total_steps)
        ts.model_cfg = meta["model_cfg"]
        extra = state.get("extra") or {}
        if extra.get("stage") == "ts" and "teacher" in extra:
            ts.teacher.load_state_dict(extra["teacher"])
            if state.get("optimizer"):
                ts.optimizer.load_state_dict(state["optimizer"])
            ts.step_count = int(extra.get("stage_step", 0))
        return ts

    def load_state_dict(self, state: dict) -> None:
        self.student.load_state_dict(state["student"])
        self.teacher.load_state_dict(state["teacher"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.step_count = int(state["step"])


def _tir(pairs: list[ScanPair], kps: list[torch.Tensor], labels: list[torch.Tensor],
         threshold: float) -> float:
    """Share of the dense pseudo-labels that are true inliers (metrics only; NaN without
    ground truth).  Reads the poses after every label and loss is computed."""
    ratios = []
    for k, pair in enumerate(pairs):
        if pair.T_target_source is None or len(labels[k]) == 0:
            continue
        T = torch.as_tensor(pair.T_target_source, dtype=torch.float32, device=kps[0].device)
        r = residuals(kps[2 * k], kps[2 * k + 1], labels[k], T)
        ratios.append(float((r < threshold).float().mean()))
    return float(np.mean(ratios)) if ratios else NAN
