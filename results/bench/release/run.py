"""The process's RSS through an Np study of 4 layouts (sweeps/np_study.toml, seed 0, 2 starts per
Np), with the programs released between pools (`search.release_programs`, the default) or kept
(`keep`: release_programs made a no-op). RSS is sampled every second and read after each pool,
before its release. Run from the repository root:

    .venv/bin/python results/bench/release/run.py release /tmp/mem_r1   # cold: compiles
    .venv/bin/python results/bench/release/run.py keep /tmp/mem_k       # warm
    .venv/bin/python results/bench/release/run.py release /tmp/mem_r2   # warm

each writes OUT/ (the sweep) and OUT.mem.json (its samples, marks and peak)."""

import json
import resource
import sys
import threading
import time
from pathlib import Path

from jaxwalk import runtime

runtime.setup_jax(x64=True)

from jaxwalk import search  # noqa: E402  (after setup_jax)
from jaxwalk.config import load_sweep  # noqa: E402


def rss_gb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1e6
    return float("nan")


def main(mode: str, out: str) -> None:
    samples, marks, stop = [], [], threading.Event()

    def sample():
        t0 = time.time()
        while not stop.is_set():
            samples.append((time.time() - t0, rss_gb()))
            time.sleep(1)

    threading.Thread(target=sample, daemon=True).start()
    if mode == "keep":
        search.release_programs = lambda: None
    run_pool = search.run_pool

    def marked(jobs, *a, **k):
        r = run_pool(jobs, *a, **k)
        marks.append(("after pool " + jobs[0].case.name, rss_gb()))
        return r

    search.run_pool = marked
    cases = [c for c in load_sweep("sweeps/np_study.toml", starts=2) if c.seed == 0]
    search.run_sweep(cases, Path(out), config_path="sweeps/np_study.toml", study="np_study")
    marks.append(("end", rss_gb()))
    stop.set()
    record = {
        "mode": mode,
        "marks": marks,
        "peak_rss_gb": max(s[1] for s in samples),
        "maxrss_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
        "samples": samples,
    }
    Path(out + ".mem.json").write_text(json.dumps(record))
    print(mode, marks, "peak", record["peak_rss_gb"])


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
