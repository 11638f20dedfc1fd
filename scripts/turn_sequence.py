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
    if len(sys.argv) not in (3, 4, 5):
        sys.exit(__doc__)
    yaws = turn_sequence(sys.argv[1], sys.argv[2], int(sys.argv[3]) if len(sys.argv) >= 4
                         else 0, float(sys.argv[4]) if len(sys.argv) == 5 else 180.0,
                         force=True)
    print(f"{len(yaws)} scans turned by yaws in [{yaws.min():.0f}, {yaws.max():.0f}] deg "
          f"-> {sys.argv[2]}")
