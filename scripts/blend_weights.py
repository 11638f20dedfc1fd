"""Weights between two checkpoints of one network: (1 - t) * A + t * B.

    python scripts/blend_weights.py A B T OUT.pt

A and B are checkpoint paths or bundled names (``default``, ``mix``, ...) of the same
widths, B usually fine-tuned from A; T in [0, 1] is B's share. Every floating-point
tensor (weights, batch-norm statistics) is blended, the batch-norm step counters are B's;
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
    load_checkpoint,
    resolve_checkpoint,
    save_state,
)


def blend(a: Path, b: Path, t: float) -> dict:
    """The checkpoint state of ``(1 - t) * a + t * b``."""
    sa, sb = load_checkpoint(a), load_checkpoint(b)
    wa, wb = sa["weights"], sb["weights"]
    if wa.keys() != wb.keys() or any(wa[k].shape != wb[k].shape for k in wa):
        raise CheckpointError(f"{a} and {b} are not the same network (layers or widths "
                              "differ)")
    weights = {k: ((1.0 - t) * wa[k] + t * v if v.is_floating_point() else v.clone())
               for k, v in wb.items()}
    extra = dict(sb.get("extra") or {})
    extra["blend"] = {"a": checkpoint_id(a), "b": checkpoint_id(b), "t": float(t)}
    return {**sb, "weights": weights, "extra": extra, "optimizer": None}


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
        save_state(args.out, blend(a, b, args.t))
    except CheckpointError as err:
        print(f"blend_weights: {err}", file=sys.stderr)
        return 1
    print(f"{args.out}: {1 - args.t:g} x {args.a} + {args.t:g} x {args.b}, "
          f"checkpoint id {checkpoint_id(args.out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
