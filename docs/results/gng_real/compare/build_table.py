import csv, re, json, sys
R = "/work/wt/i23/docs/results/gng_real/compare/"
rows = {}
for part in ("one_neuron", "two_neurons_a", "two_neurons_b"):
    try:
        for r in csv.DictReader(open(R + part + "/readings.csv")):
            r["src"] = part
            rows[r["model"]] = r
    except FileNotFoundError:
        pass
try:
    loo = json.load(open(R + "loo_neuron_cx0/readings.json"))["rows"][0]
    rows["zl:neuron_cx0"]["elpd_loo"] = loo.get("elpd_loo"); rows["zl:neuron_cx0"]["elpd_loo_se"] = loo.get("elpd_loo_se"); rows["zl:neuron_cx0"]["loo_k_above_07"] = loo.get("loo_k_above_07")
except Exception as e:
    print("no loo", e, file=sys.stderr)
pat = re.compile(r"^\s+(\S+)\s+k=(\d+) LL (\S+) BIC (\S+) held-out (\S+) iBIC (\S+) EM held-out (\S+) elpd_kfold (\S+) \(se (\S+)\)(.*) \(")
for line in open(R + "two_neurons_stopped.log").readlines() + [("A", l) for l in open(R + "two_neurons_a_printed.log")]:
    src = "two_neurons_stopped.log"
    if isinstance(line, tuple): src, line = "two_neurons_a (printed)", line[1]
    m = pat.match(line)
    if m and m.group(1) not in rows:
        d = dict(zip(["model","k","loglik","bic","heldout_loglik","ibic","em_heldout_loglik","elpd_kfold","elpd_kfold_se"], m.groups()[:9]))
        for p, v in re.findall(r"r\[(\w+)\] (\S+)", m.group(10)):
            d["r_" + p] = v
        d["src"] = src
        rows[d["model"]] = d
SHORT = {"lambda_pos": "λ+", "lambda_neg": "λ−", "psi": "ψ", "mu": "μ", "lapse": "lapse", "choice_noise": "s", "w_init": "w_init", "omega": "Ω", "eta_i": "η_i", "eta_d": "η_d"}
def f(v, nd=1):
    if v in (None, ""): return ""
    x = float(v); s = f"{x:.{nd}f}"
    return s.replace("-", "−")
order = ["gng", "rw"] + sorted([n for n in rows if n.startswith("zl:")], key=lambda n: float(rows[n]["ibic"]))
print("| model | k | LL | BIC | held-out LL | iBIC | EM held-out LL | elpd K-fold (se) | elpd PSIS-LOO (se; k > 0.7) | recovery r | part |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
for n in order:
    if n not in rows: continue
    r = rows[n]
    rec = ", ".join(f"{SHORT.get(k[2:], k[2:])} {f(v, 2)}" for k, v in r.items() if k.startswith("r_") and v != "")
    loo = f"{f(r.get('elpd_loo'))} ({f(r.get('elpd_loo_se'))}; {r.get('loo_k_above_07')})" if r.get("elpd_loo") not in (None, "") else "—"
    name = n.replace("zl:", "")
    print(f"| {name} | {r['k']} | {f(r['loglik'])} | {f(r['bic'])} | {f(r['heldout_loglik'])} | {f(r['ibic'])} | {f(r['em_heldout_loglik'])} | {f(r['elpd_kfold'])} ({f(r['elpd_kfold_se'])}) | {loo} | {rec} | {r['src']} |")
import csv as _csv
fields = list(dict.fromkeys(k for n in order if n in rows for k in rows[n]))
with open(R + "all_readings.csv", "w", newline="") as fh:
    w = _csv.DictWriter(fh, fieldnames=fields, restval="")
    w.writeheader()
    for n in order:
        if n in rows:
            w.writerow(rows[n])
