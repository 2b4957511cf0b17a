"""The whole study in the simulated cell: for each bundled product, collect, train ihVS-NVAE and
the CFIL baseline, map the latent space, evaluate both methods, and set the figures beside the
paper's Table I and success-rate figure.

    run_demo(Path("out/demo"), FULL)        # what 'ihvs demo' runs; QUICK for 'ihvs demo --quick'

The products run in parallel worker processes (one per core), each with one torch thread. What
lands in the output directory::

    data/<product>/                     the collected dataset
    models/<product>_<method>.safetensors (+ .config.yaml, .log.jsonl)   the trained models
    models/<product>_<method>.requested.yaml   the model config each was trained from
    <product>_latent.png, .json         the latent map (the paper's Fig. 2) and its fit
    <product>_<method>.json             the 'ihvs eval' report
    ticks/<product>_<method>.jsonl      every control tick of that evaluation
    success_rate.png                    success rate per stage (the paper's figure)
    summary.json, table.txt             the table and rates, the plan, wall times per step
"""

from __future__ import annotations

import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from importlib import resources
from multiprocessing import get_context
from pathlib import Path

CONFIGS = Path(str(resources.files("ihvs.configs")))
PRODUCTS = ("led_package", "cable_package")
METHODS = ("ihvs", "cfil")
METHOD_NAMES = {"ihvs": "ihVS-NVAE", "cfil": "CFIL+in-hand-view CNN"}
PRODUCT_NAMES = {"led_package": "LED package", "cable_package": "Cable package"}
# Table I of the paper (real robot), mean and std in mm.
PAPER = {
    ("ihvs", "led_package"): (2.22, 1.27), ("ihvs", "cable_package"): (1.18, 0.65),
    ("cfil", "led_package"): (6.16, 3.78), ("cfil", "cable_package"): (6.21, 2.72),
}


@dataclass(frozen=True)
class DemoPlan:
    name: str
    episodes: int  # collected per product (the paper: 60 of 20 steps)
    ihvs_epochs: int | None  # None: the model config's own
    cfil_epochs: int | None
    trials: int  # positioning trials per product and method (the paper: 30)
    sequences: int  # packing sequences (the paper: 10)
    stages: int = 4
    seed: int = 0
    start_rule: str = "step"


FULL = DemoPlan("full", episodes=60, ihvs_epochs=None, cfil_epochs=None, trials=30, sequences=10)
# The quick look keeps the paper's 60 episodes: the goal predictor learns from one in-hand image
# per episode, and with 24 it misses by 5 mm. Half the epochs still place within 1 mm.
QUICK = DemoPlan("quick", episodes=60, ihvs_epochs=50, cfil_epochs=15, trials=8, sequences=3)


def _derived_config(source: Path, out: Path, epochs: int | None, threads: int) -> Path:
    """A copy of a model config with the plan's epochs (if set) and this worker's thread count."""
    from ihvs.yamlio import read_yaml, write_yaml

    document = read_yaml(source)
    if epochs is not None:
        document["training"]["epochs"] = epochs
    document["training"]["threads"] = threads
    out.parent.mkdir(parents=True, exist_ok=True)
    write_yaml(out, document)
    return out


def run_product(product_path: Path, out: Path, plan: DemoPlan, cell_path: Path, threads: int) -> dict:
    """Collect, train, map and evaluate one product; returns its reports and wall times."""
    import torch

    from ihvs.cell import open_cell
    from ihvs.collect import collect
    from ihvs.config import check_cell_product, load_cell, load_product
    from ihvs.evaluation import EvalSettings, evaluate, summary_line
    from ihvs.latent_map import latent_map
    from ihvs.methods import train
    from ihvs.training import TrainRequest

    torch.set_num_threads(threads)
    cell_config, product = load_cell(cell_path), load_product(product_path)
    check_cell_product(cell_config, product, str(cell_path), str(product_path))
    name = product.name
    wall, reports = {}, {}

    def say(message: str) -> None:
        print(f"[{name}] {message}", flush=True)

    started = time.perf_counter()
    data = out / "data" / name
    collect(open_cell(cell_config, product), product, data, plan.episodes, plan.seed, resume=data.exists(), progress=False)
    wall["collect_s"] = time.perf_counter() - started
    say(f"collected {plan.episodes} episodes in {wall['collect_s']:.0f} s")

    models = {}
    for method, epochs, source in (("ihvs", plan.ihvs_epochs, "ihvs.yaml"), ("cfil", plan.cfil_epochs, "cfil.yaml")):
        started = time.perf_counter()
        config = _derived_config(CONFIGS / "models" / source, out / "models" / f"{name}_{method}.requested.yaml", epochs, threads)
        models[method] = out / "models" / f"{name}_{method}.safetensors"
        train(method, TrainRequest(data=data, out=models[method], model_config=config, progress=False))
        wall[f"train_{method}_s"] = time.perf_counter() - started
        say(f"trained {METHOD_NAMES[method]} ({epochs or 'configured'} epochs) in {wall[f'train_{method}_s']:.0f} s")

    started = time.perf_counter()
    latent = latent_map(models["ihvs"], data, out / f"{name}_latent.png", out / f"{name}_latent.json")
    wall["latent_map_s"] = time.perf_counter() - started
    reports["latent"] = {k: latent[k] for k in ("latent_fit", "goal_error_mm", "control_error_mm")}

    for method in METHODS:
        started = time.perf_counter()
        tick_log = out / "ticks" / f"{name}_{method}.jsonl"
        tick_log.unlink(missing_ok=True)
        settings = EvalSettings(
            trials=plan.trials, sequences=plan.sequences, stages=plan.stages, seed=plan.seed, start_rule=plan.start_rule, tick_log=tick_log,
        )
        report = evaluate(cell_config, product, models[method], settings, method=method)
        (out / f"{name}_{method}.json").write_text(json.dumps(report, indent=2) + "\n")
        reports[method] = report
        wall[f"eval_{method}_s"] = time.perf_counter() - started
        say(f"{summary_line(report)} ({wall[f'eval_{method}_s']:.0f} s)")
    return {"product": name, "wall_s": wall, "reports": reports}


def format_table(results: dict[str, dict]) -> str:
    """The paper's Table I with our figures beside its own, and the success rate per stage."""
    lines = ["Table I: positioning accuracy [mm], mean +- std. Ours: simulated cell; paper: real UR3e.", ""]
    header = f"{'method':<24}" + "".join(f"{PRODUCT_NAMES.get(p, p) + ' (ours | paper)':<36}" for p in results)
    lines += [header, "-" * len(header)]
    for method in METHODS:
        row = f"{METHOD_NAMES[method]:<24}"
        for product, result in results.items():
            p = result["reports"][method]["positioning_mm"]
            ours = f"{p['mean']:.2f} +- {p['std']:.2f}" if p["n"] else "n/a"
            paper = "{:.2f} +- {:.2f}".format(*PAPER[(method, product)]) if (method, product) in PAPER else "n/a"
            row += f"{ours + ' | ' + paper:<36}"
        lines.append(row)
    lines += ["", "Success rate after each stage (share of sequences whose first k products are all packed):", ""]
    for method in METHODS:
        for product, result in results.items():
            s = result["reports"][method]["sequential"]
            rates = "  ".join(f"{100 * r:5.0f}%" for r in s["success_rate_by_stage"]) if s["sequences"] else "n/a"
            lines.append(f"{METHOD_NAMES[method]:<24}{PRODUCT_NAMES.get(product, product):<16}{rates}   ({s['sequences']} sequences)")
    lines.append("paper: ihVS-NVAE 100% at every stage for both products; the baseline falls stage by stage.")
    approaches = sorted({r["reports"]["cfil"].get("approach", "servo") for r in results.values()})
    starts = sorted({r["reports"]["ihvs"]["sequential"]["start_rule"] for r in results.values()})
    lines.append(f"baseline's position CNN executed as: {', '.join(approaches)}; packing start rule: {', '.join(starts)}")
    return "\n".join(lines)


def plot_success(results: dict[str, dict], path: Path) -> Path:
    """The paper's success-rate figure: solid ours, dashed baseline, one colour per product."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"led_package": "tab:red", "cable_package": "tab:blue"}
    markers = {"led_package": "o", "cable_package": "s"}
    fig, ax = plt.subplots(figsize=(6.0, 4.2), dpi=120)
    curve = 0
    for product, result in results.items():
        for method, style in (("ihvs", "-"), ("cfil", "--")):
            s = result["reports"][method]["sequential"]
            if not s["sequences"]:
                continue
            stages = range(1, s["stages"] + 1)
            lift = 1.0 * (curve - 1.5)  # equal curves would hide each other
            curve += 1
            ax.plot(stages, [100 * r + lift for r in s["success_rate_by_stage"]], style, marker=markers.get(product, "o"),
                    color=colours.get(product), label=f"{METHOD_NAMES[method]}, {PRODUCT_NAMES.get(product, product)}")
    ax.set_title("success rate by stage (curves offset by up to 1.5 points to stay visible)", fontsize=9)
    ax.set_xlabel("objects packed into the box")
    ax.set_ylabel("success rate [%]")
    ax.set_ylim(-5, 105)
    ax.set_xticks(range(1, max(r["reports"]["ihvs"]["sequential"]["stages"] for r in results.values()) + 1))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def run_demo(out: Path, plan: DemoPlan, cell_path: Path | None = None, jobs: int | None = None, product_paths=None) -> dict:
    """Run the plan for each product (default: the bundled two) and write the summary."""
    products = [Path(p) for p in product_paths] if product_paths else [CONFIGS / "products" / f"{name}.yaml" for name in PRODUCTS]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cell_path = Path(cell_path or CONFIGS / "cells" / "sim.yaml")
    jobs = max(1, min(jobs or len(os.sched_getaffinity(0)), len(products)))
    threads = max(1, len(os.sched_getaffinity(0)) // jobs)
    started = time.perf_counter()
    if jobs == 1:
        finished = [run_product(path, out, plan, cell_path, threads) for path in products]
    else:
        # spawn: each worker gets its own torch and GL state, not a fork of the parent's.
        with ProcessPoolExecutor(jobs, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(run_product, path, out, plan, cell_path, threads) for path in products]
            finished = [f.result() for f in futures]
    results = {r["product"]: r for r in finished}
    table = format_table(results)
    plot_success(results, out / "success_rate.png")
    wall_s = time.perf_counter() - started
    summary = {
        "plan": asdict(plan), "jobs": jobs, "threads_per_job": threads, "wall_s": wall_s,
        "cell": str(cell_path), "product_files": [str(p) for p in products],
        "start_rule": f"{plan.start_rule}: " + ("p_0 = (x_T + pitch, y of the slot row)" if plan.start_rule == "step" else "p_0 = p_T"),
        "products": {
            name: {
                "wall_s": r["wall_s"], "latent": r["reports"]["latent"],
                **{m: {"positioning_mm": {k: r["reports"][m]["positioning_mm"][k] for k in ("mean", "std", "n")},
                       "success_rate_by_stage": r["reports"][m]["sequential"]["success_rate_by_stage"]} for m in METHODS},
            }
            for name, r in results.items()
        },
        "paper": {f"{m}/{p}": v for (m, p), v in PAPER.items()},
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "table.txt").write_text(table + "\n")
    return {"table": table, "summary": summary}
