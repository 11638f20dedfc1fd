"""`integer-ros ablate` end to end on the smoke config: variants train, score, tabulate."""

import json

import pytest
from test_train_smoke import ROOT, SMOKE, write_sequence

from integer_ros.cli.main import main
from integer_ros.train.ablation import VARIANTS, first_tir, variant_overrides


def test_variant_overrides_switch_exactly_one_component(tmp_path):
    teacher = tmp_path / "t.pt"
    full = variant_overrides("full", teacher, 7)
    assert "sti.enabled=false" in full and f"model.checkpoint={teacher}" in full
    assert "teacher_student.steps=7" in full
    for name in ("no_abcont", "no_pbsa", "no_fgc", "no_mds"):
        extra = set(variant_overrides(name, teacher, 7)) - set(full)
        assert extra == {f"{name[3:]}.enabled=false"}
    assert "model.checkpoint=none" in variant_overrides("no_sti", teacher, 7)
    from integer_ros.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown variant"):
        variant_overrides("no_magic", teacher, 7)


@pytest.mark.slow  # trains and scores each variant (~20-25 s)
def test_ablate_trains_scores_and_tabulates(tmp_path, capsys):

    from integer_ros.io.bag import convert_kitti
    from integer_ros.train.logs import read_log

    seq = write_sequence(tmp_path / "seq" / "00", n_frames=10)
    bag = tmp_path / "bag"
    convert_kitti(seq, bag)
    # the shipped weights as the shared teacher (the smoke config at their widths): a
    # teacher that labels the first pairs, so the table's tIR column is a number to check
    teacher = ROOT / "integer_ros" / "weights" / "student_kitti.pt"
    out = tmp_path / "ablate"
    common = ["--set", f"frames.sources=['{seq}']", "--set",
              f"frames.cache_dir={tmp_path / 'cache'}", "--set", "model.channels=[32,48,64,96]",
              "--set", "model.tr_channels=[48,48,48,64]", "--set", "model.out_channels=32",
              "--set", "data.max_points=30000", "--set", "fgc.num_samples=1000"]
    rc = main(["ablate", "--config", str(SMOKE), "--teacher", str(teacher), "--steps", "2",
               "--variants", "full,no_fgc", "--out", str(out), "--jobs", "2", *common,
               "--eval", str(bag), "--max-pairs-per-bin", "1", "--eval-set",
               "matching.num_samples=300", "--eval-set", "model.num_threads=1"])
    assert rc == 0, (out / "full" / "train.out").read_text()[-2000:]
    printed = capsys.readouterr().out
    assert "w/o FGC" in printed and "tIR@1st" in printed
    data = json.loads((out / "table3.json").read_text())
    assert [r["variant"] for r in data["rows"]] == ["full", "no_fgc"]
    labelled = 0
    for r in data["rows"]:
        assert (out / r["variant"] / "student.pt").is_file()
        # the table's tIR is the log's: the mean over the head of stage 2 (1 of 2 steps)
        # of the steps with pseudo-labels; NaN only where that head has no label at all
        ts = [x for x in read_log(out / r["variant"] / "log.csv") if x["stage"] == "ts"]
        assert len(ts) == 2
        tirs = [float(x["tir"]) for x in ts[:1] if float(x["num_labels"]) > 0]
        assert all(0.0 <= t <= 1.0 for t in tirs), tirs  # a labelled step with poses: finite
        tir = r["tir_first"]
        if tirs:
            assert tir == pytest.approx(sum(tirs) / len(tirs)), (tir, tirs)
            labelled += 1
        else:
            assert tir != tir, tir
        assert r["summary"]["pairs"] > 0
    # the teacher labels the first pair of both variants (FGC on or off): a tIR that is
    # never computed, or labels that never come, cannot pass as a NaN column
    assert labelled == 2, data["rows"]
    assert set(VARIANTS) >= {"full", "no_abcont", "no_pbsa", "no_fgc", "no_mds", "no_sti"}


def test_first_tir_is_the_mean_over_the_head_of_stage_2(tmp_path):
    log = tmp_path / "log.csv"
    rows = [("sti", "nan")] * 3 + [("ts", v) for v in ("0.5", "nan", "0.7", "0.1", "0.1")]
    log.write_text("stage,step,tir\n" + "".join(f"{s},{i},{t}\n" for i, (s, t) in
                                                 enumerate(rows)))
    assert first_tir(log, 0.6) == pytest.approx(0.6)  # ts rows 1-3: 0.5, nan, 0.7
    assert first_tir(log, 0.01) == pytest.approx(0.5)  # at least one row
    assert first_tir(log, 1.0) == pytest.approx(1.4 / 4)
    log.write_text("stage,step,tir\nsti,0,nan\n")
    assert first_tir(log, 0.5) != first_tir(log, 0.5)  # no stage 2: NaN
