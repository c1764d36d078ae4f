"""Training wall time per LASA shape on S^2: the paper's settings against fast settings.

    .venv/bin/python bench/bench_training.py [--shapes WShape ...] [--configs paper fast]
                                             [--methods rsds] [--threads 1] [--n-starts 1000]
                                             [--seeds 0 1 2]

For every shape, configuration, method and seed (0 unless --seeds) it trains one model, times
it, and measures
what the study measures (skills/metrics.py, docs/metrics.md): success rate from 1000 uniform
starts, DTWD on the held-out demonstration and its mean over the training ones, velocity MSE.
Each non-paper configuration is compared with the paper's: ``dtwd_ratio`` = its DTWD / the
paper configuration's DTWD on the same shape, method and seed (target: 100% success and a
ratio within 1.10).  Prints one JSON document on stdout; progress goes to stderr.

Configurations (epochs, learning rate, x0.1 decay epoch, subsample of the 1000 samples; and
optionally ``schedule`` step | cosine with ``lr_decay`` its factor (cosine: lr down to
lr * lr_decay over the epochs), ``dtype`` 64 | 32: 32 trains in float32, then the model is
cast to float64, re-checked (invertibility) and evaluated in float64, as it would be served;
``n_charts`` and ``steps_per_chart`` of the flow, 4 and 8 by default; any other field of
``models.TrainSettings`` by its name, for instance ``compile_steps=1`` or ``speed_weight=1``):
    paper  2000 epochs, lr 1e-3, decay at 1000, every 10th sample (100 per demonstration)
    fast   200 epochs, lr 1e-2, decay at 150, every 20th sample (the study's setting)
    fast100  the same with 100 epochs, decay at 75
Wall times are of a single process with ``--threads`` torch threads on this machine; the
machine's load is reported beside them, because a shared machine slows everything down.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

_DEFAULTS = {"schedule": "step", "lr_decay": 0.1, "dtype": 64, "n_charts": 4,
             "steps_per_chart": 8}
CONFIGS = {
    "paper": {"epochs": 2000, "lr": 1e-3, "lr_decay_epoch": 1000, "subsample": 10},
    # the study's setting (docs/results.md): 10x fewer epochs, 10x the learning rate, half the data
    "fast": {"epochs": 200, "lr": 1e-2, "lr_decay_epoch": 150, "subsample": 20},
    "fast100": {"epochs": 100, "lr": 1e-2, "lr_decay_epoch": 75, "subsample": 20},
}


def parse_config(text: str) -> tuple[str, dict]:
    """'paper', 'fast', or 'name:epochs=300,lr=0.01,lr_decay_epoch=200,subsample=20'
    (keys not given take the paper's values; also schedule=cosine, lr_decay=0.01, dtype=32)."""
    if text in CONFIGS:
        return text, {**_DEFAULTS, **CONFIGS[text]}
    name, _, rest = text.partition(":")
    if not rest:
        raise argparse.ArgumentTypeError(
            f"unknown configuration {text!r}; valid: {sorted(CONFIGS)} or NAME:key=value,...")
    cfg = {**_DEFAULTS, **CONFIGS["paper"]}
    extra = _extra_settings()
    for item in rest.split(","):
        key, _, value = item.partition("=")
        if key in extra:
            cfg[key] = _parse_setting(key, value, extra[key])
            continue
        if key not in cfg:
            raise argparse.ArgumentTypeError(
                f"unknown key {key!r}; valid: {sorted(cfg)} or a TrainSettings field")
        cfg[key] = float(value) if key in ("lr", "lr_decay") else value \
            if key == "schedule" else int(value)
    if cfg["schedule"] not in ("step", "cosine") or cfg["dtype"] not in (32, 64):
        raise argparse.ArgumentTypeError(f"schedule: step or cosine, dtype: 32 or 64 ({text})")
    return name, cfg


# the TrainSettings fields that _settings sets itself (from the configuration's own keys above,
# or as the study does); a configuration names any other field directly
_OWN_KEYS = {"epochs", "lr", "lr_decay_epoch", "subsample", "schedule", "lr_decay", "dtype",
             "n_charts", "steps_per_chart", "method", "seed", "samples_per_demo",
             "num_threads", "lr_schedule"}


def _extra_settings() -> dict:
    """{TrainSettings field: its default} for the fields a configuration may set by name."""
    import dataclasses

    from models import TrainSettings

    return {f.name: f.default for f in dataclasses.fields(TrainSettings)
            if f.name not in _OWN_KEYS}


def _parse_setting(key: str, text: str, default):
    """A TrainSettings field's value from its text, typed as its default (bool: 0/1/true/false;
    None defaults: a number, or 'none'); the field's own check runs when the settings are made."""
    if text.lower() == "none":
        return None
    if isinstance(default, bool):
        if text.lower() not in ("0", "1", "true", "false"):
            raise argparse.ArgumentTypeError(f"{key}: 0, 1, true or false, got {text!r}")
        return text.lower() in ("1", "true")
    if isinstance(default, str):
        return text
    try:
        if default is None:  # an optional number: an integer where it reads as one
            return int(text) if text.lstrip("+-").isdigit() else float(text)
        return int(text) if isinstance(default, int) else float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{key}: a number, got {text!r}") from None


def _settings(cfg: dict, method: str, epochs: int, seed: int = 0):
    """The study's TrainSettings for a configuration (skills/study.py: every sample of the
    subsampled data), with this process's torch threads."""
    import torch

    from models import TrainSettings
    from skills.evaluate import trained_kind

    return TrainSettings(method=trained_kind(method), epochs=epochs, lr=cfg["lr"],
                         lr_decay_epoch=cfg["lr_decay_epoch"], lr_decay=cfg["lr_decay"],
                         lr_schedule=cfg["schedule"], dtype=f"float{cfg['dtype']}",
                         n_charts=cfg["n_charts"], steps_per_chart=cfg["steps_per_chart"],
                         seed=seed, samples_per_demo=None,
                         num_threads=torch.get_num_threads(),
                         **{k: v for k, v in cfg.items() if k not in _OWN_KEYS})


def time_epochs(shape: str, method: str, cfg: dict, epochs: int) -> dict:
    """Wall time of the first ``epochs`` epochs of a configuration, extrapolated to all of them
    (per-epoch cost is constant: full batch, fixed data); no metrics (the model is unfinished)."""
    import models
    from skills.lasa import load_shape

    skill = load_shape(shape, subsample=cfg["subsample"])
    stamps = []
    models.train(skill.train_demos, skill.manifold, _settings(cfg, method, epochs),
                 progress=True, callback=lambda e, loss: stamps.append(time.perf_counter()))
    per_epoch = (stamps[-1] - stamps[0]) / max(len(stamps) - 1, 1)
    return {"shape": shape, "method": method, **cfg, "timed_epochs": epochs,
            "s_per_epoch": round(per_epoch, 4),
            "train_time_s": round(per_epoch * cfg["epochs"], 1), "extrapolated": True}


def run_one(shape: str, method: str, cfg: dict, n_starts: int, seed: int = 0) -> dict:
    import torch

    from skills.evaluate import as_projected, evaluate_model, train_model
    from skills.lasa import load_shape

    skill = load_shape(shape, subsample=cfg["subsample"])
    model, train_s = train_model(skill, _settings(cfg, method, cfg["epochs"], seed),
                                 progress=True)
    extra = {}
    if cfg["dtype"] != 64:  # served in float64: cast, then check and measure it there
        model = _as_float64(model)
        extra["max_step_lipschitz_f64"] = round(float(model.max_step_lipschitz(
            torch.cat([x for x, _ in skill.train_demos])).max()), 4)
    if model.kind != method:
        model = as_projected(model)
    start = time.perf_counter()
    row, _ = evaluate_model(model, skill, n_starts=n_starts)
    return {"shape": shape, "method": method, "seed": seed, **cfg,
            "train_time_s": round(train_s, 2),
            "eval_time_s": round(time.perf_counter() - start, 2),
            "s_per_epoch": round(train_s / cfg["epochs"], 4),
            "n_train_samples": model.metadata.get("n_train_samples"),
            "final_loss": model.metadata["loss_history"][-1],
            **{k: row[k] for k in ("success_rate", "dtwd", "dtwd_train", "velocity_mse")},
            **extra}


def _as_float64(model):
    """A float32-trained model in float64, its attractor re-projected onto the manifold."""
    import torch

    model = model.double()
    with torch.no_grad():
        model.attractor.copy_(model.manifold.projx(model.attractor))
    return model.eval()


def main(argv: list[str] | None = None) -> int:
    from models import MODEL_KINDS

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--shapes", nargs="+", default=["WShape"])
    parser.add_argument("--configs", nargs="+", type=parse_config,
                        default=[parse_config(c) for c in CONFIGS])
    parser.add_argument("--methods", nargs="+", default=["rsds"], choices=MODEL_KINDS)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--n-starts", type=int, default=1000)
    parser.add_argument("--time-only-above", type=int, default=None, metavar="EPOCHS",
                        help="for configurations with more epochs than this, time only this "
                             "many epochs and extrapolate (no metrics)")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    results = []
    runs = [(shape, name, cfg, method, seed) for shape in args.shapes
            for name, cfg in args.configs for method in args.methods for seed in args.seeds]
    for shape, name, cfg, method, seed in runs:
        load0 = os.getloadavg()[0]
        print(f"{shape} {method} {name} seed {seed} {cfg}", file=sys.stderr, flush=True)
        cap = args.time_only_above
        if cap is not None and cfg["epochs"] > cap:
            r = time_epochs(shape, method, cfg, cap)
        else:
            r = run_one(shape, method, cfg, args.n_starts, seed)
        r = {"config": name, **r, "load_avg_1min_before": round(load0, 2),
             "load_avg_1min_after": round(os.getloadavg()[0], 2)}
        results.append(r)
        print(json.dumps(r), file=sys.stderr, flush=True)
    paper = {(r["shape"], r["method"], r.get("seed", 0)): r for r in results
             if r["config"] == "paper"}
    for r in results:
        ref = paper.get((r["shape"], r["method"], r.get("seed", 0)))
        if ref is not None and r is not ref and "dtwd" in ref and "dtwd" in r:
            r["dtwd_ratio"] = round(r["dtwd"] / ref["dtwd"], 3)
            r["meets_target"] = bool(r["success_rate"] >= 100.0 and r["dtwd_ratio"] <= 1.10)
    out = {"benchmark": "lasa-s2-training", "python": platform.python_version(),
           "torch": torch.__version__, "cpu_count": os.cpu_count(), "threads": args.threads,
           "machine": platform.machine(), "results": results}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
