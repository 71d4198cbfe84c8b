"""Each variant's first 24 paper starts against SLSQP's point of the same start
(results/bench/peers_24) and the default augmented Lagrangian's (results/paper: the first 24
of results/bench/sqp_r3/search.json's against_cost_J): a markdown table on stdout."""

import json
from pathlib import Path

here = Path(__file__).parent
slsqp = json.loads((here / "../peers_24/peers.json").read_text())["solvers"]["slsqp"]["starts"]
rows = [
    "| variant | certified | within 1 % of SLSQP (first 8) | in the 6.3978 J minimum | "
    "above 7 J | best (J) | linearisations | solve (s) | ms of wall per linearisation |",
    "|---|---|---|---|---|---|---|---|---|",
]
variants = sorted(p.parent.name for p in here.glob("*/search.json"))
al = json.loads((here / "../sqp_r3/search.json").read_text())["starts"][:24]
al_within = [a["against_cost_J"] <= b["cost_J"] * 1.01 for a, b in zip(al, slsqp)]
rows.append(
    f"| AL, penalty 0.1 (the default, results/paper) | "
    f"{sum(a['against_certified'] for a in al)} | "
    f"{sum(al_within)} ({sum(al_within[:8])}) | "
    f"{sum(abs(a['against_cost_J'] - 6.3978) < 5e-4 for a in al)} | "
    f"{sum(a['against_cost_J'] > 7 for a in al)} | "
    f"{min(a['against_cost_J'] for a in al):.4f} | | | |"
)
for n in variants:
    d = json.loads((here / n / "search.json").read_text())
    s = d["starts"]
    w = [a["certified"] and a["cost_J"] <= b["cost_J"] * 1.01 for a, b in zip(s, slsqp)]
    r, pen = d["config"]["solver"]["sqp_rounds"], d["config"]["solver"]["penalty_init"]
    rows.append(
        f"| SQP, R = {r}, penalty {pen:g} | {sum(a['certified'] for a in s)} | "
        f"{sum(w)} ({sum(w[:8])}) | "
        f"{sum(abs(a['cost_J'] - 6.3978) < 5e-4 for a in s)} | {sum(a['cost_J'] > 7 for a in s)} | "
        f"{d['best_certified_J']:.4f} | {d['evaluations_used']} | {d['solve_s']:.0f} | "
        f"{1000 * d['solve_s'] / d['evaluations_used']:.1f} |"
    )
print("\n".join(rows))
