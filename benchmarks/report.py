"""Render the JSON of `benchmarks/run.py` as the Markdown tables of docs/benchmarks.md.

    python benchmarks/report.py results/benchmark.json > docs/benchmarks.md
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any


def _f(x: Any, digits: int = 1) -> str:
    if x is None or (isinstance(x, float) and x != x):
        return "–"
    if isinstance(x, (int, float)) and abs(x) >= 1e5:
        return f"{x:.2e}"
    return f"{x:.{digits}f}" if isinstance(x, float) else str(x)


def render(doc: dict[str, Any], source: str) -> str:
    """The Markdown page of one benchmark JSON (`source`: its path, for the command line)."""
    m = doc.get("machine", {})
    out = [
        "# Speed figures",
        "",
        f"`python benchmarks/run.py --json {source}`{' --quick' if doc.get('quick') else ''}"
        f" on {m.get('cpus', '?')} CPUs, Python {m.get('python', '?')}, numpy "
        f"{m.get('versions', {}).get('numpy', m.get('numpy', '?'))}, numba "
        f"{m.get('versions', {}).get('numba', '?')}. Every ratio compares two things measured "
        "in the same run.",
        "",
    ]
    if doc.get("note"):
        out += [f"Note: {doc['note']}.", ""]
    out += _predictors(doc) + _jit(doc.get("jit")) + _interactive(doc)
    out += _wrapper(doc.get("wrapper")) + _replay(doc.get("replay"))
    out += _learned(doc.get("learned_inference")) + _scale(doc.get("bench_scale"))
    return "\n".join(out)


def _predictors(doc: dict[str, Any]) -> list[str]:
    preds = doc.get("predictors", {})
    ref = doc.get("reference_loop", {})
    hw = doc.get("highway_env", {})
    sizes = sorted({int(n) for v in preds.values() for n in v}, key=int)
    if not ref:
        return []
    out = [
        "## Predictors (horizon 60 steps on curved lanes)",
        "",
        "`agent_steps_per_s` = agents x steps / wall time of one `predict`;"
        " `vs_reference_loop` and `vs_highway_env`: how many times faster than a per-agent"
        " Python loop of Algorithm 1 and than highway-env's"
        " `predict_trajectory_constant_speed` per agent-step; `vs_write_bound`: our time over"
        " the time to fill an array the size of the output (1 is the memory bound).",
        "",
        "`seconds`: one whole `predict` (association + routes + compiled rollout; the"
        " model keeps its `MapIndex`); `rollout`: the kernel alone on the prepared plan.",
        "",
        "| predictor | N | seconds (ms) | rollout (ms) | agent-steps/s | vs reference loop |"
        " vs highway-env | vs write bound |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, per_n in preds.items():
        for n in sizes:
            r = per_n.get(str(n))
            if not r or "vs_reference_loop" not in r:
                continue
            out.append(
                f"| {name} | {n} | {_f(1e3 * r.get('seconds', float('nan')), 3)} | "
                f"{_f(1e3 * r.get('rollout_seconds', float('nan')), 3)} | "
                f"{_f(r['agent_steps_per_s'])} | "
                f"{_f(r['vs_reference_loop'])} | {_f(r['vs_highway_env'])} | "
                f"{_f(r['vs_write_bound'])} |"
            )
    out += ["", "| N | reference loop agent-steps/s | highway-env agent-steps/s |",
            "|---:|---:|---:|"]
    for n in sorted(ref, key=int):
        out.append(f"| {n} | {_f(ref[n]['agent_steps_per_s'])} | "
                   f"{_f(hw.get(n, {}).get('agent_steps_per_s'))} |")
    out.append("")
    return out


def _jit(jit: dict[str, Any] | None) -> list[str]:
    if not jit:
        return []
    return [f"numba: cold compile in a fresh process with an empty cache "
            f"{_f(jit.get('cold_compile_s'))} s ({_f(jit.get('cold_compile_cpu_s'))} s CPU), "
            f"a warm (cached) start {_f(jit.get('warm_s'), 2)} s; "
            f"{jit.get('threads')} threads.", ""]


def _interactive(doc: dict[str, Any]) -> list[str]:
    pf = doc.get("particle_filter")
    preds = doc.get("predictors", {})
    if not pf:
        return []
    out = ["## Interactive models", "",
            f"Particle filter update, {pf.get('vehicles')} vehicles x "
            f"{pf.get('particles')} particles: {_f(pf.get('update_ms'), 3)} ms mean "
            f"(target < {pf.get('target_update_ms', 1.0)} ms).", "",
            "| predictor | N | agent-steps/s | predict ms | observe ms |",
            "|---|---:|---:|---:|---:|"]
    for name in ("ls-idm", "glk-idm"):
        for n, r in sorted(preds.get(name, {}).items(), key=lambda kv: int(kv[0])):
            out.append(f"| {name} | {n} | {_f(r.get('agent_steps_per_s'))} | "
                       f"{_f(r.get('predict_ms'), 2)} | {_f(r.get('observe_ms'), 2)} |")
    out.append("")
    return out


def _wrapper(wrapper: dict[str, Any] | None) -> list[str]:
    if not wrapper:
        return []
    out = ["## PredictionWrapper overhead", "",
            "Wrapped step time / bare step time - 1, glk-cv features and three scored models,"
            " same seed and actions (target < 0.05).", "",
            "| env | overhead ratio | wrapper update only | bare step ms |",
            "|---|---:|---:|---:|"]
    for env_id, r in wrapper.items():
        bare = r.get("bare_step_ms", r.get("bare_ms"))
        out.append(f"| {env_id} | {_f(r.get('overhead_ratio'), 3)} | "
                   f"{_f(r.get('wrapper_only_ratio'), 3)} | {_f(bare)} |")
    out.append("")
    return out


def _replay(rep: dict[str, Any] | None) -> list[str]:
    if not rep:
        return []
    return ["## Replay env", "",
            f"{rep.get('vehicles')} replayed vehicles in view, no rendering.", "",
            "| mode | steps/s |", "|---|---:|",
            f"| LogReplay | {_f(rep.get('steps_per_s'))} |",
            f"| ContinuousAction | {_f(rep.get('continuous_steps_per_s'))} |",
            f"| reactive IDM | {_f(rep.get('idm_steps_per_s'))} |",
            f"| LogReplay + PredictionWrapper (glk-cv features, glk-cv scored) | "
            f"{_f(rep.get('wrapped_steps_per_s'))} |",
            f"| LogReplay + PredictionWrapper (glk-idm features; cv, glk-cv, glk-idm "
            f"scored) | {_f(rep.get('wrapped_idm_steps_per_s'))} |",
            f"| highway-fast-v0 (same run) | {_f(rep.get('highway_fast_steps_per_s'))} |",
            "",
            f"`vs_highway_fast` = {_f(rep.get('vs_highway_fast'))}x (targets: >= 1000 steps/s"
            " and >= 10x).", ""]


def _learned(doc: dict[str, Any] | None) -> list[str]:
    if not doc:
        return []
    out = ["## Learned predictor", "", "`predict` of the shipped `learned` checkpoint (one torch "
           "thread) against the compiled glk-cv at the same N.", "",
           "| N | learned ms | glk-cv ms | learned / glk-cv |", "|---:|---:|---:|---:|"]
    for n, r in sorted(doc.get("learned", {}).items(), key=lambda kv: int(kv[0])):
        g = doc.get("glk_cv", {}).get(n, {})
        out.append(f"| {n} | {_f(1e3 * r['seconds'], 2)} | {_f(1e3 * g.get('seconds', 0.0), 2)}"
                   f" | {_f(r.get('vs_glk_cv'))} |")
    return [*out, ""]


def _scale(doc: dict[str, Any] | None) -> list[str]:
    if not doc:
        return []
    w, r = doc.get("workers_2", {}), doc.get("ray_local", {})
    loads = [x for pair in doc.get("load_avg_1min") or [] for x in (pair or []) if x is not None]
    load = f"{min(loads):.1f}-{max(loads):.1f}" if loads else "not recorded"
    out = ["## glk-bench scale-out", "",
           f"{doc.get('recordings')} synthetic recordings of {_f(doc.get('recording_s'))} s at "
           f"{_f(doc.get('fps'))} fps, models {', '.join(doc.get('models', []))}; serial "
           f"{_f(doc.get('serial_s'))} s; identical results: {doc.get('identical_results')}; "
           f"medians of {doc.get('repeats', 1)} back-to-back repeats, load average {load}.",
           "", "| backend | start-up s | wall s | speedup | target | first task starts s | "
           "utilisation | tail s | peak RSS / single run |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    rows = [("--workers 2: this process + 1 spawned (start-up inside the speedup)", w),
            ("2 spawned, this process only collects (before; same definition)",
             doc.get("workers_2_spawned", {})),
            (f"Ray local, num_cpus={r.get('num_cpus')} (start-up apart)", r)]
    for label, b in rows:
        if not b:
            continue
        tl = (b.get("timeline_per_repeat") or [{}])[0]
        out.append(f"| {label} | {_f(b.get('startup_s'))} | {_f(b.get('wall_s'))} | "
                   f"{_f(b.get('speedup'), 2)} | {_f(b.get('target_speedup'))} | "
                   f"{_f(tl.get('first_start_s'))} | {_f(tl.get('utilisation'), 2)} | "
                   f"{_f(tl.get('tail_s'))} | {_f(b.get('peak_rss_ratio'), 2)} |")
    fresh = w.get("fresh_process")
    if fresh:
        out += ["", f"`--workers 2` from a fresh interpreter (its first task loads numba's "
                f"cache): {_f(fresh.get('wall_s'))} s, {_f(fresh.get('speedup'), 2)}x the "
                f"median serial; the parent's peak RSS {_f(fresh.get('parent_peak_rss_mb'))} MB."]
    return [*out, ""]


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    path = Path(args[0])
    print(render(json.loads(path.read_text()), str(path)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
