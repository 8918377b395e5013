"""The Stan half of benchmarks/bench_bayes.py, run by a python that has pystan 3.9 (not zltorch).

    python run_stan.py SPEC.json RESULT.json          # build (if needed) and sample
    python run_stan.py SPEC.json RESULT.json --build-only

SPEC: {"stan_file", "data", "seed", "chains", "draws", "warmup", "max_depth"}. The model is built
by httpstan's own build function called directly, not through pystan's HTTP client: the client
gives up after aiohttp's 300 s default, which a C++ build of a Stan model exceeds on a loaded
machine. The build lands in httpstan's cache (XDG_CACHE_HOME decides where), so stan.build then
finds it there. RESULT: build_s (0 when the cache already held the model, with cached true),
the cache hit's own seconds (stan.build), sample_s, the draws of A, tau, mu_A, mu_tau by chain,
and the sampler's divergences and leapfrog steps.
"""

import asyncio
import json
import re
import sys
import time

import httpstan.cache
import httpstan.compile
import httpstan.models

# hBayesDM's files open with an #include of its licence header, which is not shipped with them,
# and declare arrays in the syntax Stan 2.33 removed: "int x[N, T];" -> "array[N, T] int x;"
OLD_ARRAY = re.compile(r"^(\s*)((?:int|real)(?:<[^>]*>)?)\s+(\w+)\[([^\]]+)\];")


def program_code(path):
    with open(path) as fh:
        return "".join(OLD_ARRAY.sub(r"\1array[\4] \2 \3;", line) for line in fh
                       if not line.startswith("#include"))


def cached(name):
    try:
        httpstan.models.import_services_extension_module(name)
    except KeyError:
        return False
    return True


def build(code):
    """Build into httpstan's cache as its POST /models handler does; seconds (0 if cached)."""
    name = httpstan.models.calculate_model_name(code)
    if cached(name):
        return name, 0.0, True
    t0 = time.time()
    httpstan.cache.delete_model_directory(name)
    _, warnings = httpstan.compile.compile(code, f"model_{name.split('/')[1]}")
    httpstan.cache.dump_stanc_warnings(warnings, name)
    output = asyncio.run(httpstan.models.build_services_extension_module(code))
    httpstan.cache.dump_services_extension_module_compiler_output(output, name)
    return name, time.time() - t0, False


def main(argv):
    spec = json.load(open(argv[1]))
    code = program_code(spec["stan_file"])
    name, build_s, was_cached = build(code)
    out = {"model": name, "build_s": build_s, "cached": was_cached,
           "cache_dir": str(httpstan.cache.cache_directory())}
    if "--build-only" not in argv:
        import stan

        t0 = time.time()
        post = stan.build(code, data=spec["data"], random_seed=spec["seed"])
        t1 = time.time()
        fit = post.sample(num_chains=spec["chains"], num_samples=spec["draws"],
                          num_warmup=spec["warmup"], max_depth=spec["max_depth"])
        t2 = time.time()
        out.update(cache_hit_s=t1 - t0, sample_s=t2 - t1)
        for var in ("A", "tau", "mu_A", "mu_tau"):
            out[var] = fit[var].tolist()          # (dims..., draws * chains), chain-major
        out["divergent"] = int(fit["divergent__"].sum())
        out["n_leapfrog"] = int(fit["n_leapfrog__"].sum())
    with open(argv[2], "w") as fh:
        json.dump(out, fh)


if __name__ == "__main__":
    main(sys.argv)
