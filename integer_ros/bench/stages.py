"""`bench --sections stages`: the cost of each stage of one registration.

Stages, on KITTI-size scans (real when present, see :func:`~.common.load_scans`):

  decode       PointCloud2 bytes -> Cloud (integer_ros.io.pointcloud2), per scan, numpy only
  preprocess   range crop and point cap (integer_ros.registration.preprocess), per scan
  voxelise     one batched level-0 sparse tensor (sparse_tensor.from_points), per scan
  kernel maps  neighbour tables and row pairs (integer_ros.model.sparse.maps), per scan: the
               first forward of a fresh tensor builds them, so this is that forward minus
               a second one on the same tensor (maps cached); its median is the median of
               those differences
  backbone     the ResUNet's features of the ``matching.num_samples`` sampled voxels with the
               maps cached (ResUNet.features_at, as the registrator runs it), per scan
  all voxels   the same network's full forward (features of every voxel), maps cached, per
               scan: what the backbone row costs without the restricted last level
  matching     one-way NN between the two scans' sampled features, per pair
  sc2pcr       SC2-PCR on those correspondences, per pair
  total        Registrator.register(source, target), raw scans in, per pair

Run ``k`` uses the pair of frames ``(k, k + 1)`` (on the 11 real scans: ``k`` modulo 10).
``--weights A,B`` times each network on the same pairs, runs interleaved, a column each
(named ``cpu-<file stem>``). With ``--baseline`` a ``cpu-baseline`` column times the same
stages with the kernels of :mod:`~integer_ros.bench.kernels`'s baseline (pure-PyTorch
maps, GEMM SC2 product), runs of the two interleaved so that load on the machine hits
both alike.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np

from integer_ros.bench import kernels
from integer_ros.bench.common import (
    BenchError,
    bench_model,
    bench_registrator,
    consecutive,
    devices,
    frame_count,
    load_scans,
    resize,
    stats_ms,
    voxel_override,
)
from integer_ros.bench.options import BenchOptions

STAGES = ("decode", "preprocess", "voxelise", "kernel maps", "backbone", "all voxels",
          "matching", "sc2pcr", "total")
PER = {"matching": "pair", "sc2pcr": "pair", "total": "pair"}


def _message(points: np.ndarray):
    """A PointCloud2-like object of a scan, as a driver sends it (x y z intensity)."""
    from integer_ros.io.cloud import Cloud
    from integer_ros.io.pointcloud2 import encode_fields

    fields, step, data = encode_fields(Cloud(points))
    return SimpleNamespace(header=SimpleNamespace(frame_id="velodyne", stamp=SimpleNamespace(
        sec=0, nanosec=0)), height=1, width=len(points), fields=fields, point_step=step,
        row_step=step * len(points), is_bigendian=False, is_dense=True, data=data)


def _scan_stages(model, points, reg, device, sync) -> tuple[dict, object, np.ndarray]:
    """Seconds of the per-scan stages of one scan; its sample's features and keypoints."""
    import torch

    from integer_ros.io.pointcloud2 import cloud_from_msg
    from integer_ros.model.sparse.tensor import from_points
    from integer_ros.registration.preprocess import prepare_points

    d = reg.cfg.data
    msg = _message(points)
    out = {}
    t0 = time.perf_counter()
    cloud = cloud_from_msg(msg)
    out["decode"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    pts = prepare_points(cloud.points, d.min_range, d.max_range, d.max_points)
    out["preprocess"] = time.perf_counter() - t0
    with torch.no_grad():
        t0 = time.perf_counter()
        batch = from_points([pts], d.voxel_size, device, model.in_channels)
        sync()
        out["voxelise"] = time.perf_counter() - t0
        sample = reg._sample(len(batch.tensor))
        rows = torch.as_tensor(sample, device=device)
        t0 = time.perf_counter()
        model.features_at(batch.tensor, rows)  # builds the kernel maps of this tensor's cache
        sync()
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        feats = model.features_at(batch.tensor, rows)  # (S, D), maps cached
        sync()
        out["backbone"] = time.perf_counter() - t0
        model(batch.tensor)  # builds what only the full forward uses (its CSR sums)
        t0 = time.perf_counter()
        model(batch.tensor)
        sync()
        out["all voxels"] = time.perf_counter() - t0
    out["kernel maps"] = max(cold - out["backbone"], 0.0)
    return out, feats, batch.keypoints[0][sample]


def _pair_stages(reg, src, tgt, device, sync) -> dict:
    """Seconds of matching and SC2-PCR on a described pair ``(feats, keypoints)`` of the
    two samples."""
    import torch

    from integer_ros.registration.matching import match_features
    from integer_ros.registration.sc2pcr.estimator import sc2pcr

    c = reg.cfg
    (fs, ks), (ft, kt) = src, tgt
    out = {}
    t0 = time.perf_counter()
    si, ti, _ = match_features(fs, ft, mode=c.matching.mode, topk=c.matching.topk)
    sync()
    out["matching"] = time.perf_counter() - t0
    a = torch.as_tensor(ks, device=device)[si]
    b = torch.as_tensor(kt, device=device)[ti]
    t0 = time.perf_counter()
    sc2pcr(a, b, c.sc2pcr, seed=c.registration.seed)
    sync()
    out["sc2pcr"] = time.perf_counter() - t0
    return out


def _widths(mcfg) -> dict:
    return {"channels": list(mcfg.channels), "tr_channels": list(mcfg.tr_channels)}


def _networks(device: str, weights: tuple[str, ...], overrides: list[str]) -> dict:
    """``{label: (model, ModelConfig, weights path, Registrator)}``: the bench network for
    ``()``, else one per checkpoint (``default``: the shipped weights), labelled by file stem."""
    if not weights:
        model, mcfg, path = bench_model(device)
        return {"": (model, mcfg, path, bench_registrator(device, overrides=overrides)[0])}
    from integer_ros.model.checkpoint import (
        model_from_checkpoint,
        recorded_voxel_size,
        resolve_checkpoint,
    )

    nets = {}
    for spec in weights:
        path = resolve_checkpoint(spec)
        if path is None:
            raise BenchError(f"--weights '{spec}' names no checkpoint")
        model, meta = model_from_checkpoint(path, device)
        voxel = recorded_voxel_size(meta)  # the network is timed on its own grid
        reg, _ = bench_registrator(device, overrides=[*overrides, *voxel_override(voxel)])
        reg.load_weights(path)
        nets[path.stem] = (model, meta["model_cfg"], str(path), reg)
    if len(nets) < len(weights):
        raise BenchError("--weights: two checkpoints share a file name")
    return nets


def bench_device(device: str, repeats: int, points: int, source: str, warmup: int = 1,
                 variants: tuple[str, ...] = ("new",), weights: tuple[str, ...] = (),
                 samples: int = 0) -> dict:
    """Per-stage statistics on ``device``: ``{variant: {stage: stats_ms}}``, plus the setup.

    Each run times every variant (kernels) of every network on the same pair, one after
    the other; a variant's key is ``kernels`` or, with several ``weights``,
    ``kernels:label``.
    """
    from integer_ros.bench.common import synchronize

    nets = _networks(device, weights, [f"matching.num_samples={samples}"] if samples else [])
    keys = [(v, label) for label in nets for v in variants]
    name = {(v, label): v if len(nets) == 1 else f"{v}:{label}" for v, label in keys}
    first = next(iter(nets.values()))
    available = frame_count(source)
    picks = [consecutive(k, 1, available) for k in range(warmup + repeats)]
    frames = sorted({f for p in picks for f in p})
    scans = load_scans(source, frames)
    clouds = {f: resize(c, points, seed=f) for f, c in zip(frames, scans.clouds)}
    times = {name[k]: {s: [] for s in STAGES} for k in keys}

    def sync() -> None:
        synchronize(device)

    for k, (ta, fb) in enumerate(picks):
        a, b = clouds[ta], clouds[fb]
        for v, label in keys:
            model, _, _, reg = nets[label]
            with kernels.variant(v):
                sa, fa, ka = _scan_stages(model, a, reg, device, sync)
                sb, fb_, kb = _scan_stages(model, b, reg, device, sync)
                sp = _pair_stages(reg, (fa, ka), (fb_, kb), device, sync)
                t0 = time.perf_counter()
                reg.register(b, a)
                sync()
                total = time.perf_counter() - t0
            if k < warmup:
                continue
            tv = times[name[v, label]]
            for s in STAGES:
                if s in sp:
                    tv[s].append(sp[s])
                elif s == "total":
                    tv[s].append(total)
                else:
                    tv[s] += [sa[s], sb[s]]
    return {"stats": {v: {s: stats_ms(t) for s, t in tv.items()} for v, tv in times.items()},
            "weights": ", ".join(n[2] for n in nets.values()),
            "widths": _widths(first[1]),
            "networks": {label: {"weights": n[2], "widths": _widths(n[1])}
                         for label, n in nets.items()},
            "scans": scans.source, "points_mean": float(np.mean([len(c) for c in clouds.values()])),
            "num_samples": first[3].cfg.matching.num_samples}


def run(args: BenchOptions) -> dict:
    """The section's figures: one column per device (cuda only where available), and a
    ``cpu-baseline`` column with ``--baseline``."""
    per_dev = {}
    for dev in devices():
        variants = ("new", "baseline") if args.baseline and dev == "cpu" else ("new",)
        weights = tuple(w.strip() for w in args.weights.split(",") if w.strip())
        per_dev[dev] = bench_device(dev, args.repeats, args.points, args.scan_source,
                                    variants=variants, weights=weights, samples=args.samples)
    columns = {}
    for dev, r in per_dev.items():
        for key, stats in r["stats"].items():
            v, _, label = key.partition(":")
            columns[dev + ("" if v == "new" else f"-{v}") + (f"-{label}" if label else "")] = stats
    first = next(iter(per_dev.values()))
    rows = [{"stage": s, "per": PER.get(s, "scan"), **{c: st[s] for c, st in columns.items()}}
            for s in STAGES]
    return {"rows": rows, "devices": list(columns), "weights": first["weights"],
            "widths": first["widths"], "networks": first["networks"], "scans": first["scans"],
            "points_mean": first["points_mean"], "num_samples": first["num_samples"]}


def format_lines(res: dict) -> list[str]:
    devs = res["devices"]
    lines = [f"stages: {res['scans']}, {res['points_mean']:.0f} points per scan, "
             f"{res['num_samples']} matched samples; weights: {res['weights']}; widths "
             + "; ".join(f"{n['widths']['channels']}/{n['widths']['tr_channels']}"
                         for n in res["networks"].values()),
             f"{'stage':<12} {'per':<5}" + "".join(f" {d + ' med ms':>13} {d + ' p95 ms':>13}"
                                                   for d in devs)]
    for r in res["rows"]:
        lines.append(f"{r['stage']:<12} {r['per']:<5}" + "".join(
            f" {r[d]['median_ms']:>13.1f} {r[d]['p95_ms']:>13.1f}" for d in devs))
    if "cpu-baseline" in devs:
        lines.append("cpu-baseline / cpu (median): " + ", ".join(
            f"{r['stage']} {_ratio(r['cpu-baseline'], r['cpu'])}" for r in res["rows"]))
    return lines


def _ratio(before: dict, after: dict) -> str:
    return (f"{before['median_ms'] / after['median_ms']:.1f}x" if after["median_ms"] > 0
            else "-")
