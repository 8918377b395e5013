"""A slow, plain-Python transcription of the ZL equations (Gutnisky & Zanutto 2004, Eqs. 1-9) and of
one Table 2 move, for ONE agent, written from the paper and docs/model.md rather than from the
batched code.  Used only by the tests, as the independent reference the batched network must match.
"""

from __future__ import annotations

import math


class ScalarZL:
    """One agent. ``p`` is a dict of plain floats (the numeric ZLParams fields of this agent),
    ``opt`` a dict of the options (w_bound, trace_reset, no_response, response_steps, ...)."""

    def __init__(self, n_cs, n_r, p, opt, aversive=True):
        self.n_cs, self.n_r, self.p, self.opt, self.aversive = n_cs, n_r, p, opt, aversive
        self.t_cs = [0.0] * n_cs
        self.t_us = 0.0
        self.t_r = [0.0] * n_r
        self.vx = [0.0] * (n_cs + n_r)
        self.w = [[p["w_init"]] * (2 + n_cs) for _ in range(n_r)]
        self.active = -1      # response being executed
        self.left = 0         # steps of it still to come

    def reset_traces(self):
        self.t_cs = [0.0] * self.n_cs
        self.t_us = 0.0
        self.t_r = [0.0] * self.n_r
        self.active, self.left = -1, 0

    def step(self, cs, us, noise, pick, noise_level=0.0, can_respond=True, override=-1,
             force=False):
        """One time step; returns (P, [Y_j], response started or -1)."""
        p = self.p
        eps, beta = p["epsilon"], p["beta"]
        # R_j(n): 1 for the response being executed (triggered at an earlier step).
        executing = self.left > 0
        r_now = [1.0 if (executing and j == self.active) else 0.0 for j in range(self.n_r)]
        # Eq. 1 / Eq. 2 for every CS and for the US.
        for i in range(self.n_cs):
            if cs[i] > 0:
                self.t_cs[i] = self.t_cs[i] * (1 - eps) + eps * cs[i]
            else:
                self.t_cs[i] = self.t_cs[i] * (1 - beta)
        if us > 0:
            self.t_us = self.t_us * (1 - eps) + eps * us
        else:
            self.t_us = self.t_us * (1 - beta)
        # Eq. 3
        for j in range(self.n_r):
            self.t_r[j] = self.t_r[j] * (1 - beta) + eps * (1 - self.t_r[j]) * r_now[j]
        traces = self.t_cs + self.t_r
        # Eq. 7, then Eq. 4 and Eq. 5
        v = [2.0 / (1.0 + math.exp(-p["kappa"] * a)) - 1.0 for a in self.vx]
        x = p["v_us"] * self.t_us
        for k in range(len(traces)):
            x += v[k] * traces[k]
        P = p["xi"] / (1.0 + math.exp(-p["nu"] * (x - p["sigma"])))
        # Eq. 6, VX bounded by ±vx_max
        eta = p["eta_i"] if us > 0 else p["eta_d"]
        for k in range(len(traces)):
            a = self.vx[k] + eta * traces[k] * (us - x)
            self.vx[k] = max(-p["vx_max"], min(p["vx_max"], a))
        # Eq. 8 with the weights of step n-1
        q = [P, self.t_us] + list(self.t_cs)
        y = []
        for j in range(self.n_r):
            s = sum(self.w[j][k] * q[k] for k in range(len(q)))
            y.append(s + noise_level * noise[j])
        # execution: one response at a time, the largest Y above mu
        started = -1
        if executing:
            self.left -= 1
            if self.left == 0:
                self.active = -1
        elif can_respond and (force or max(y) > p["mu"]):
            best = max(range(self.n_r), key=lambda j: (y[j], -j))
            started = override if override >= 0 else best
            self.active, self.left = started, self.opt["response_steps"]
        # Eq. 9 for the single picked neuron
        if P < p["omega"]:
            lam = p["lambda_pos"] if self.aversive else -p["lambda_pos"]
        else:
            lam = -p["lambda_neg"] if self.aversive else p["lambda_neg"]
        j = pick
        for k in range(len(q)):
            a = p["psi"] * self.w[j][k] + p["phi"] * lam * q[k] * self.t_r[j]
            if self.opt["w_bound"] == "clip":
                a = max(-p["w_max"], min(p["w_max"], a))
            self.w[j][k] = a
        return P, y, started

    def move(self, cs, us_if, noise, pick, random_move, random_response):
        """One move of Table 2 (steps 0..move_steps-1). noise[t][j], pick[t]. Returns
        (response, us_delivered)."""
        o, p = self.opt, self.p
        if o["trace_reset"] == "move":
            self.reset_traces()
        responded, response, us_value, us_start = False, -1, 0.0, None
        for t in range(o["move_steps"]):
            cs_t = cs if t < o["cs_steps"] else [0.0] * self.n_cs
            us_t = 0.0
            if us_start is not None and us_start <= t < us_start + o["us_steps"]:
                us_t = us_value
            level = p["explore_noise"] if (t >= o["explore_noise_step"] and not responded) else 0.0
            force = (t == o["cs_steps"] - 1 and not responded and o["no_response"] == "random")
            override = random_response if (random_move or force) else -1
            _, _, started = self.step(cs_t, us_t, noise[t], pick[t], level,
                                      can_respond=(t < o["cs_steps"] and not responded),
                                      override=override, force=force)
            if started >= 0:
                responded, response = True, started
                us_value = us_if[started]
                us_start = t + 1 + o["response_steps"]
        return response, responded and us_value > 0
