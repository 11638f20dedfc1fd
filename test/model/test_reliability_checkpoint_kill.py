"""kill -9 a process that writes rotated checkpoints in a loop, repeatedly: nothing broken.

The kills repeat until at least ``MID_WRITE`` of them have landed mid-write (a temp file
left behind proves the process died between creating it and its rename), so the test
cannot pass on kills that all fell between two writes."""

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from integer_ros.model.checkpoint import load_checkpoint
from integer_ros.train.adapt import CheckpointRotation

KILLS = 8  # at least this many kills
MID_WRITE = 2  # ... of which this many mid-write
MAX_KILLS = 40
KEEP = 3

# The adapt node's write path: save_checkpoint to the rotation's next name, then prune.
WRITER = r"""
import sys, torch
torch.set_num_threads(1)
from integer_ros.train.adapt import CheckpointRotation
from integer_ros.model.checkpoint import save_checkpoint
from integer_ros.config import ModelConfig
from integer_ros.model.backbone import ResUNet

rotation = CheckpointRotation(sys.argv[1], keep=int(sys.argv[2]))
found = rotation.checkpoints()
step = rotation.step_of(found[0]) + 1 if found else 0
cfg = ModelConfig()
model = ResUNet(cfg)
print("ready", flush=True)
while True:
    save_checkpoint(rotation.path(step), model, cfg, step=step)
    rotation.prune()
    step += 1
"""


def _start(folder: Path) -> subprocess.Popen:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(folder), str(KEEP)],
                            stdout=subprocess.PIPE, text=True, env=env)
    assert proc.stdout.readline().strip() == "ready"
    return proc


@pytest.mark.slow  # starts and kills a writer process until kills land mid-write (~30-40 s)
def test_checkpoint_writer_survives_kill_9_mid_write(tmp_path):
    rng = random.Random(8)
    rotation = CheckpointRotation(tmp_path, KEEP)
    temps_seen, mid_write, kills, last_step = 0, 0, 0, -1
    while kills < MAX_KILLS and (kills < KILLS or mid_write < MID_WRITE):
        kills += 1
        proc = _start(tmp_path)
        time.sleep(rng.uniform(0.2, 1.2))
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(10) == -signal.SIGKILL
        temps = list(tmp_path.glob(".*.tmp"))
        temps_seen += len(temps)
        mid_write += bool(temps)
        found = rotation.checkpoints()
        assert found, "no checkpoint survived"
        assert not {p.name for p in found} & {p.name for p in temps}
        for p in found:  # every file that looks like a checkpoint loads
            state = load_checkpoint(p)
            assert state["step"] == rotation.step_of(p)
        newest = rotation.step_of(found[0])
        assert newest >= last_step  # a restart resumes after the newest, never rewinds
        last_step = newest
        # extra files only from a kill between rename and prune
        assert len(found) <= KEEP + 1
        rotation.clean_temp()  # what the adapt node does at start
        assert not list(tmp_path.glob(".*.tmp"))
    assert mid_write >= MID_WRITE, f"{kills} kills, none of {MID_WRITE} landed mid-write"
    assert last_step >= KILLS  # every run wrote something
    print(f"{kills} kills, {mid_write} mid-write ({temps_seen} temp files), newest step "
          f"{last_step}")
