"""summary.md of run.sh: the compile benches of 8bcaa2c and of the stored executables, run by
run (part 1 at commit 378d530, part 2 at the commit after it that added bench compile --pool)."""

import json
from pathlib import Path

here = Path(__file__).parent
parts = [
    ("Part 1: 2, 2 and 1 devices, the default pool (run 3 has other shapes)", here),
    ("Part 2: 2 and 1 devices, 6 lanes per device in both", here / "counts"),
]
lines = [
    "# What compiling costs a sweep: before and after the stored CPU executables",
    "",
    "`sh results/bench/compile/run.sh`: `sweeps/compile_bench.toml` (6 gaits, 2 starts each) run",
    "in processes of their own on one cache that starts empty; the commit before the change",
    "(8bcaa2c) first, then the change.",
    "",
    "The stored executables were removed after these runs: a one-device sweep resuming a killed",
    "one failed to run the executables the killed process had stored (README: \"One compile for",
    "every device, measured and removed\").",
    "",
]
for title, folder in parts:
    if not (folder / "compile.json").exists():
        continue
    lines += [
        f"## {title}",
        "",
        "| code | run | devices | wall (s) | the solve's compile (s) | programs traced / loaded "
        "| executables compiled / loaded | peak RSS (GB) |",
        "|---|---|---|---:|---:|---|---|---:|",
    ]
    for name, file in [("8bcaa2c", "compile_8bcaa2c.json"), ("stored executables", "compile.json")]:
        res = json.loads((folder / file).read_text())
        for r in res["runs"]:
            lines.append(
                f"| {name} | {r['run']} | {r['devices']} | {r['wall_s']:.0f} | "
                f"{r['solve_compile_s']:.1f} | {r['programs_traced']} / {r['programs_loaded']} | "
                f"{r['executables_compiled']} / {r['executables_loaded']} | "
                f"{r['peak_rss_gb']:.1f} |"
            )
    lines += ["", f"Machine: {res['machine']['cpu']}, {res['machine']['cores']} cores.", ""]
(here / "summary.md").write_text("\n".join(lines))
print("\n".join(lines))
