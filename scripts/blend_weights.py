"""Weights between two checkpoints of one network: (1 - t) * A + t * B.

    python scripts/blend_weights.py A B T OUT.pt

A and B are checkpoint paths or bundled names (``default``, ``mix``, ...) of the same
widths, B usually fine-tuned from A; T in [0, 1] is B's share. Every floating-point
tensor (weights, batch-norm statistics) is blended, the batch-norm step counters are B's
(the EMA step of training, ``integer_ros.train.optim.ema_update``);
the model config, training config and voxel size are B's, and ``extra.blend`` records
both sources' checkpoint ids and T. The result is an ordinary checkpoint:
``integer-ros evaluate ... --compare learned@OUT.pt`` scores it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from integer_ros.model.checkpoint import (  # noqa: E402
    CheckpointError,
    checkpoint_id,
    model_from_checkpoint,
    resolve_checkpoint,
    save_checkpoint,
)
from integer_ros.train.optim import ema_update  # noqa: E402


def blend(a: Path, b: Path, t: float, out: Path) -> None:
    """Write ``(1 - t) * a + t * b`` to ``out``: the teacher's EMA step with A as the
    teacher and B as the student at momentum ``1 - t``."""
    net, meta_a = model_from_checkpoint(a)
    net_b, meta_b = model_from_checkpoint(b)
    shapes = [{k: v.shape for k, v in n.state_dict().items()} for n in (net, net_b)]
    if shapes[0] != shapes[1]:
        raise CheckpointError(f"{a} and {b} are not the same network (layers or widths "
                              "differ)")
    ema_update(net, net_b, 1.0 - t)
    extra = {**meta_b["extra"], "blend": {"a": meta_a["id"], "b": meta_b["id"], "t": t}}
    save_checkpoint(out, net, meta_b["model_cfg"], meta_b["train_config"], extra,
                    step=meta_b["step"])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", help="checkpoint path or bundled name (share 1 - T)")
    p.add_argument("b", help="checkpoint path or bundled name (share T)")
    p.add_argument("t", type=float, help="B's share, 0..1")
    p.add_argument("out", type=Path, help="the blended checkpoint to write")
    args = p.parse_args()
    if not 0.0 <= args.t <= 1.0:
        p.error(f"T must lie in [0, 1], got {args.t}")
    try:
        a, b = resolve_checkpoint(args.a), resolve_checkpoint(args.b)
        if a is None or b is None:
            p.error("both A and B must name weights (a path or a bundled name)")
        blend(a, b, args.t, args.out)
    except CheckpointError as err:
        print(f"blend_weights: {err}", file=sys.stderr)
        return 1
    print(f"{args.out}: {1 - args.t:g} x {args.a} + {args.t:g} x {args.b}, "
          f"checkpoint id {checkpoint_id(args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
