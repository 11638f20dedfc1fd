"""Turn every scan of a KITTI sequence by its own random yaw (integer_ros/sim/turned.py).

    python scripts/turn_sequence.py SEQ_DIR OUT_DIR [SEED [MAX_YAW_DEG]]

MAX_YAW_DEG (default 180, the full circle) bounds each scan's yaw, so two scans of a
pair differ by up to twice that.

Then `integer-ros convert-kitti OUT_DIR BAG` and `integer-ros evaluate BAG ...` score the
same pairs as the unturned sequence, each scan at a random heading.
"""

import sys

from integer_ros.sim.turned import turn_sequence

if __name__ == "__main__":
    args = sys.argv[1:]
    if len(args) not in (2, 3, 4):
        sys.exit(__doc__)
    seed = int(args[2]) if len(args) > 2 else 0
    max_yaw = float(args[3]) if len(args) > 3 else 180.0
    yaws = turn_sequence(args[0], args[1], seed, max_yaw, force=True)
    print(f"{len(yaws)} scans turned by yaws in [{yaws.min():.0f}, {yaws.max():.0f}] deg "
          f"-> {args[1]}")
