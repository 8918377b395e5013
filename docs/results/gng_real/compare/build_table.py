"""The readings table of docs/fitting.md ("Every reading by every criterion") from the parts in
this folder: the readings.csv of each finished run, the PSIS-LOO of loo_neuron_cx0/, and the
printed rows of the run stopped for time (two_neurons_stopped.log), whose files were never
written. Prints the Markdown table and writes all_readings.csv.

    python docs/results/gng_real/compare/build_table.py
"""

import csv
import json
import re
from pathlib import Path

HERE = Path(__file__).resolve().parent
PARTS = ("one_neuron", "two_neurons_a", "two_neurons_b")
LOGS = (("two_neurons_stopped.log", "two_neurons_stopped.log"),)
ROW = re.compile(r"^\s+(\S+)\s+k=(\d+) LL (\S+) BIC (\S+) held-out (\S+) iBIC (\S+) "
                 r"EM held-out (\S+) elpd_kfold (\S+) \(se (\S+)\)(.*) \(")
FIELDS = ("model", "k", "loglik", "bic", "heldout_loglik", "ibic", "em_heldout_loglik",
          "elpd_kfold", "elpd_kfold_se")
SHORT = {"lambda_pos": "λ+", "lambda_neg": "λ−", "psi": "ψ", "mu": "μ", "choice_noise": "s",
         "omega": "Ω", "eta_i": "η_i", "eta_d": "η_d"}


def number(v, digits=1) -> str:
    if v in (None, ""):
        return ""
    return f"{float(v):.{digits}f}".replace("-", "−")


def collect() -> dict:
    rows = {}
    for part in PARTS:
        path = HERE / part / "readings.csv"
        if path.exists():
            for r in csv.DictReader(open(path)):
                rows[r["model"]] = {**r, "src": part}
    loo_path = HERE / "loo_neuron_cx0" / "readings.json"
    if loo_path.exists():
        loo = json.loads(loo_path.read_text())["rows"][0]
        for key in ("elpd_loo", "elpd_loo_se", "loo_k_above_07"):
            rows["zl:neuron_cx0"][key] = loo.get(key)
    for name, src in LOGS:
        for line in open(HERE / name):
            m = ROW.match(line)
            if m and m.group(1) not in rows:
                d = dict(zip(FIELDS, m.groups()[:9]))
                d.update({f"r_{p}": v for p, v in re.findall(r"r\[(\w+)\] (\S+)", m.group(10))})
                rows[d["model"]] = {**d, "src": src}
    return rows


def main() -> None:
    rows = collect()
    zl = sorted((n for n in rows if n.startswith("zl:")), key=lambda n: float(rows[n]["ibic"]))
    order = [n for n in ("gng", "rw") if n in rows] + zl
    print("| model | k | LL | BIC | held-out LL | iBIC | EM held-out LL | elpd K-fold (se) | "
          "elpd PSIS-LOO (se; k > 0.7) | recovery r | part |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for n in order:
        r = rows[n]
        rec = ", ".join(f"{SHORT.get(k[2:], k[2:])} {number(v, 2)}" for k, v in r.items()
                        if k.startswith("r_") and v != "")
        loo = "—"
        if r.get("elpd_loo") not in (None, ""):
            loo = f"{number(r['elpd_loo'])} ({number(r['elpd_loo_se'])}; {r['loo_k_above_07']})"
        cells = [n.replace("zl:", ""), r["k"], *(number(r[c]) for c in FIELDS[2:7]),
                 f"{number(r['elpd_kfold'])} ({number(r['elpd_kfold_se'])})", loo, rec, r["src"]]
        print("| " + " | ".join(str(c) for c in cells) + " |")
    fields = list(dict.fromkeys(k for n in order for k in rows[n]))
    with open(HERE / "all_readings.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields, restval="")
        w.writeheader()
        w.writerows(rows[n] for n in order)


if __name__ == "__main__":
    main()
