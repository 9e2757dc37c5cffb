"""The chain-game experiment (DESIGN §3 A) as a Python API.

``R`` robots each pick one of ``A`` actions; every robot runs only the distribution update
(:func:`torchcomm.team.gradient_step`) against its copies of the others, and a
communication policy decides who asks whom for a fresh copy. The whole θ sweep
(``len(thetas) x trials`` teams) is **one** batched :func:`torchcomm.team.run_team` call
with a per-trial ``theta`` tensor ``[E, 1, 1]``; each reference policy (all-to-all,
random, none) is one more call on the same initial distributions.

Choices (config fields, written with every run):

- ``alpha = 0.5``, ``beta = BetaSchedule(1.0, 0.95, 0.05)``: with these all-to-all reaches
  ``E[g] = R - 1 = 3`` by iteration 100.
- ``noise_scale = 0.1``: std of the noise on the teammates' conditional utilities in the
  planner's beliefs; ``particles = 10``, ``horizon = 3``.
- ``init = "random"``: every robot's ``q0`` is drawn uniformly on the simplex from the seed,
  so trials differ (``"uniform"`` makes every all-to-all trial identical). The same ``q0``
  are used for every θ and every reference policy (common random numbers).
- Seeds: every random stream has its own seed ``subseed(seed, purpose)`` (a hash of both):
  ``"q0"`` draws ``q0``; ``"planned"`` drives the sweep's planner noise and channel; the
  reference's name its policy — so adding or removing a reference does not change the other
  rows, and runs with neighbouring base seeds (a sweep's ``--grid seed=0:8``) share no stream.
- Channel perfect (every request answered), so request counts equal delivered counts.
- ``belief = "particles"`` (today's particle table); another value (e.g. ``"gaussian"``) is
  passed to the planner as ``belief=`` and only then.
- ``calibration = False``: with ``True`` the planned policy is wrapped in
  :class:`torchcomm.staleness.MeasuredPolicy` (no decision changes) and ``results.json`` gains
  ``sigma_calibration`` (``z = e / σ`` at every delivered reply, per θ and per staleness τ).
- ``calibrated = False``: with ``True`` the θ sweep runs
  :class:`torchcomm.staleness.CalibratedPlanner` (issue #9: noise scale fitted online per pair;
  the chain game has no candidate sets, so no change model and no prior apply) and is always
  measured.

Measured per θ and per reference policy (:class:`PolicyResult`): ``E_q[g]`` per iteration
(mean and sample std over trials), the communication rate ``delivered / (R (R-1) I)``
and relative to θ = 0, the ``R x R`` mean request counts per trial (requester rows,
replier columns), requests per iteration.

Example:
    >>> cfg = ChainGameConfig(trials=2, iterations=3, thetas=(0.0, 1e-2), references=("none",))
    >>> res = run_chain_game(cfg, progress=False)
    >>> [r.name for r in res.rows]
    ['planned_theta=0', 'planned_theta=0.01', 'none']
    >>> len(res.row(theta=0.0).utility_mean)
    3
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import platform
import time
from pathlib import Path
from typing import Any, Sequence

import torch

from torchcomm.comm import make_channel, make_policy
from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment.config import ConfigError
from torchcomm.experiment.config import require as _require
from torchcomm.experiment.runtime import open_run
from torchcomm.team import BetaSchedule, gradient_step, run_team

__all__ = [
    "EXPERIMENT",
    "REFERENCES",
    "BetaConfig",
    "ChainGameConfig",
    "PolicyResult",
    "ChainGameResults",
    "run_chain_game",
    "write_outputs",
    "plot_utility",
    "plot_requests",
    "plot_requests_per_iteration",
    "plot_calibration",
    "requests_markdown",
    "claims",
    "check_device",
]

EXPERIMENT = "chain_game"
#: Reference policies, in the order their seeds are assigned.
REFERENCES = ("all-to-all", "random", "none")
CHANNELS = ("perfect", "bernoulli", "none")
DTYPES = {"float32": torch.float32, "float64": torch.float64}


@dataclasses.dataclass(frozen=True)
class BetaConfig:
    """Temperature schedule ``beta_n = max(beta_min, beta0 * gamma**n)``."""

    beta0: float = 1.0
    gamma: float = 0.95
    beta_min: float = 0.05


@dataclasses.dataclass(frozen=True)
class ChainGameConfig:
    """Config of the chain-game experiment (defaults: the full DESIGN §3 A sweep).

    Attributes:
        robots: ``R``.
        actions: ``A`` (= ``K``).
        iterations: planning iterations per trial.
        trials: trials per θ (and per reference policy).
        seed: base seed (see the module docstring for how it is split).
        thetas: the swept uncertainty bounds θ of ``planned(horizon, θ)``.
        horizon: ``T`` of the planner.
        particles: ``P`` particles per belief / noisy node.
        alpha: step size of the distribution update.
        noise_scale: std of the belief noise on conditional utilities.
        beta: temperature schedule.
        init: initial distributions, ``"random"`` (uniform on the simplex) or ``"uniform"``.
        references: reference policies run beside the sweep (subset of :data:`REFERENCES`).
        random_p: request probability of the ``random`` reference.
        channel: ``"perfect"``, ``"bernoulli"`` (loss ``channel_loss``) or ``"none"``.
        channel_loss: loss probability of the Bernoulli channel.
        report_theta: the θ whose request matrix heads ``requests.md`` / ``requests.png``
            (the nearest swept θ is used).
        belief: ``"particles"`` (today's) or another belief of the planner (passed as ``belief=``).
        calibration: measure the calibration of σ (``sigma_calibration`` in results.json).
        calibrated: run :class:`torchcomm.staleness.CalibratedPlanner` instead of today's planner.
        device: torch device of the batch (``"cpu"``, ``"cuda"``).
        dtype: ``"float32"`` or ``"float64"``.
    """

    robots: int = 4
    actions: int = 4
    iterations: int = 100
    trials: int = 100
    seed: int = 0
    thetas: tuple[float, ...] = (0.0, 1e-4, 3e-4, 1e-3, 3e-3, 5e-3, 7e-3, 1e-2, 3e-2, 1e-1)
    horizon: int = 3
    particles: int = 10
    alpha: float = 0.5
    noise_scale: float = 0.1
    beta: BetaConfig = BetaConfig()
    init: str = "random"
    references: tuple[str, ...] = REFERENCES
    random_p: float = 0.2
    channel: str = "perfect"
    channel_loss: float = 0.0
    report_theta: float = 1e-3
    belief: str = "particles"
    calibration: bool = False
    calibrated: bool = False
    device: str = "cpu"
    dtype: str = "float64"  # theta = 0 means "any sigma > 0": float64 keeps sigma ~1e-12 near convergence

    def __post_init__(self):
        for name, lo in (("robots", 2), ("actions", 1), ("iterations", 1), ("trials", 1), ("horizon", 1),
                         ("particles", 1)):
            v = getattr(self, name)
            _require(isinstance(v, int) and not isinstance(v, bool) and v >= lo,
                  f"{name}: expected an int >= {lo}, got {v!r}")
        _require(isinstance(self.seed, int) and self.seed >= 0, f"seed: expected an int >= 0, got {self.seed!r}")
        _require(all(isinstance(t, (int, float)) and not math.isnan(t) and t >= 0 for t in self.thetas),
              f"thetas: expected numbers >= 0, got {self.thetas!r}")
        _require(len(set(self.thetas)) == len(self.thetas), f"thetas: expected distinct values, got {self.thetas!r}")
        _require(self.alpha > 0, f"alpha: expected > 0, got {self.alpha!r}")
        _require(self.noise_scale >= 0, f"noise_scale: expected >= 0, got {self.noise_scale!r}")
        b = self.beta
        _require(b.beta0 > 0 and b.beta_min > 0 and 0 < b.gamma <= 1,
              f"beta: expected beta0 > 0, beta_min > 0, gamma in (0, 1], got {b!r}")
        from sims.chain import INITS

        _require(self.init in INITS, f"init: expected one of {INITS}, got {self.init!r}")
        bad = [r for r in self.references if r not in REFERENCES]
        _require(not bad, f"references: expected a subset of {REFERENCES}, got {self.references!r}")
        _require(len(set(self.references)) == len(self.references), f"references: duplicates in {self.references!r}")
        _require(self.thetas or self.references, "thetas and references: expected at least one policy to run")
        _require(0 <= self.random_p <= 1, f"random_p: expected a probability in [0, 1], got {self.random_p!r}")
        _require(self.channel in CHANNELS, f"channel: expected one of {CHANNELS}, got {self.channel!r}")
        _require(0 <= self.channel_loss <= 1, f"channel_loss: expected a probability in [0, 1], got {self.channel_loss!r}")
        _require(self.report_theta >= 0, f"report_theta: expected >= 0, got {self.report_theta!r}")
        _require(isinstance(self.belief, str) and self.belief, f"belief: expected a belief name, got {self.belief!r}")
        _require(not (self.calibrated and self.belief != "particles"),
                 f"belief: the calibrated planner uses the particle table, got belief={self.belief!r} with calibrated=True")
        _require(self.dtype in DTYPES, f"dtype: expected one of {tuple(DTYPES)}, got {self.dtype!r}")
        _require(isinstance(self.device, str) and self.device, f"device: expected a device string, got {self.device!r}")

    @property
    def scenario(self) -> str:
        """Short scenario label for run names, e.g. ``R4A4``."""
        return f"R{self.robots}A{self.actions}"


def subseed(seed: int, purpose: str) -> int:
    """A seed for one random stream of a run: a hash of the base seed and the stream's name.

    Streams of runs with different base seeds never coincide (unlike ``seed + k``).
    """
    digest = hashlib.sha256(f"{seed}:{purpose}".encode()).digest()
    return int.from_bytes(digest[:8], "little") & (2**63 - 1)


def _theta_label(theta: float) -> str:
    return f"{theta:g}"


@dataclasses.dataclass
class PolicyResult:
    """The measured numbers of one θ (policy ``planned``) or one reference policy.

    ``I`` iterations, ``R`` robots. Lists are plain Python floats (exactly what results.json holds).
    """

    name: str  # "planned_theta=0.001", "all-to-all", "random_p=0.2", "none"
    policy: str  # "planned", "all-to-all", "random", "none"
    theta: float | None  # θ for planned rows, None for references
    comm_rate: float  # delivered / (R I), averaged over trials
    comm_rate_rel_theta0: float | None  # comm_rate / comm_rate(θ = 0); None without a θ = 0 row
    utility_mean: list  # [I]  mean over trials of E_q[g] after iteration n
    utility_std: list  # [I]  sample std over trials
    utility_final: float  # utility_mean[-1]
    utility_auc: float  # mean of utility_mean over iterations (area under the curve / I)
    requests: list  # [R][R]  mean request count per trial, requester x replier
    requests_per_iteration: list  # [I]  mean requests per trial at iteration n (all pairs)
    comm_rate_per_iteration: list  # [I]  delivered / (R) at iteration n
    requests_by_iteration: list  # [I][R][R]  mean requests per trial at iteration n, per pair
    confidence: list  # [I][R]  mean over trials of max_k q^i[k] after iteration n (convergence)

    @classmethod
    def from_dict(cls, d: dict) -> "PolicyResult":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"PolicyResult: unknown keys {sorted(unknown)}")
        return cls(**d)


@dataclasses.dataclass
class ChainGameResults:
    """Everything :func:`run_chain_game` measured — the content of ``results.json``."""

    run_name: str
    config: ChainGameConfig
    rows: list  # [PolicyResult]: the θ sweep in config order, then the references
    timing: dict  # seconds: sweep_s, sweep_iteration_s [I], references_s {name: s}, total_s
    environment: dict  # torch version, device, threads, cpu count, platform

    experiment: str = EXPERIMENT
    #: calibration of σ (``config.calibration`` or ``config.calibrated``): the report θ's
    #: summary (``z_std``, ``coverage_1sigma``, ``n``, ``by_tau``, ...) plus ``rows`` per θ; else None
    sigma_calibration: dict | None = None

    def row(self, theta: float | None = None, policy: str | None = None) -> PolicyResult:
        """The row of θ (planned) or of a reference ``policy``."""
        for r in self.rows:
            if theta is not None and r.theta is not None and r.theta == theta:
                return r
            if theta is None and policy is not None and r.policy == policy:
                return r
        raise KeyError(f"no row with theta={theta!r} policy={policy!r}; have {[r.name for r in self.rows]}")

    @property
    def sweep(self) -> list:
        """The planned rows (θ sweep), in config order."""
        return [r for r in self.rows if r.policy == "planned"]

    @property
    def references(self) -> list:
        return [r for r in self.rows if r.policy != "planned"]

    def report_row(self) -> PolicyResult | None:
        """The swept θ nearest to ``config.report_theta`` (log distance; θ = 0 only if asked)."""
        sweep = self.sweep
        if not sweep:
            return None
        t0 = self.config.report_theta

        def dist(r):
            if t0 == 0 or r.theta == 0:
                return 0.0 if r.theta == t0 else math.inf
            return abs(math.log(r.theta) - math.log(t0))

        best = min(sweep, key=dist)
        return best if dist(best) < math.inf else sweep[0]

    def to_dict(self) -> dict:
        d = {
            "experiment": self.experiment,
            "run_name": self.run_name,
            "config": _config.to_dict(self.config),
            "timing": self.timing,
            "environment": self.environment,
            "results": [dataclasses.asdict(r) for r in self.rows],
        }
        if self.sigma_calibration is not None:  # absent by default: results.json as before
            d["sigma_calibration"] = self.sigma_calibration
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ChainGameResults":
        return cls(
            run_name=d["run_name"],
            config=_config.from_dict(ChainGameConfig, d["config"]),
            rows=[PolicyResult.from_dict(r) for r in d["results"]],
            timing=d["timing"],
            environment=d["environment"],
            experiment=d.get("experiment", EXPERIMENT),
            sigma_calibration=d.get("sigma_calibration"),
        )

    @classmethod
    def load(cls, path) -> "ChainGameResults":
        """Read ``results.json`` (a file, or a run folder holding one)."""
        return cls.from_dict(_log.read_results(path))

    def summary_rows(self) -> list:
        """One flat dict per row (the CSV / printed table)."""
        return [
            {"name": r.name, "policy": r.policy, "theta": r.theta, "comm_rate": r.comm_rate,
             "comm_rate_rel_theta0": r.comm_rate_rel_theta0, "utility_final": r.utility_final,
             "utility_final_std": r.utility_std[-1], "utility_auc": r.utility_auc}
            for r in self.rows
        ]

    def table(self) -> str:
        """A plain-text summary table."""
        lines = [f"{'policy':<22} {'comm rate':>9} {'vs θ=0':>7} {'E[g] final':>10} {'AUC':>6}"]
        for s in self.summary_rows():
            rel = "" if s["comm_rate_rel_theta0"] is None else f"{100 * s['comm_rate_rel_theta0']:.1f}%"
            lines.append(f"{s['name']:<22} {100 * s['comm_rate']:>8.2f}% {rel:>7} "
                         f"{s['utility_final']:>10.3f} {s['utility_auc']:>6.3f}")
        return "\n".join(lines)


# ----------------------------------------------------------------------------- running


def check_device(cfg: ChainGameConfig) -> torch.device:
    """The config's device, or :class:`ConfigError` if torch cannot use it here."""
    try:
        device = torch.device(cfg.device)
    except (RuntimeError, ValueError) as e:
        raise ConfigError(f"device: expected a torch device such as 'cpu' or 'cuda', got {cfg.device!r} ({e})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device: {cfg.device!r} requested but CUDA is not available (torch {torch.__version__})")
    return device


def _progress(progress, total: int):
    """``(bar, owned)``: ``None`` = tqdm on a TTY only, ``True`` always, ``False`` never, or a bar."""
    if progress is False:
        return None, False
    if progress is None or progress is True:
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=EXPERIMENT, unit="it", disable=None if progress is None else False,
                    leave=False), True
    return progress, False


def _rows_from(name, policy, theta, utility, requests, delivered, confidence, R) -> PolicyResult:
    """Metrics of one group of trials: utility ``[I, E]``, requests/delivered ``bool [I, E, R, R]``,
    confidence ``[I, E, R]``."""
    u = utility.detach().to("cpu", torch.float64)
    req = requests.detach().to("cpu", torch.float64)
    dl = delivered.detach().to("cpu", torch.float64)
    I, E = u.shape
    mean = u.mean(1)
    std = u.std(1) if E > 1 else torch.zeros_like(mean)
    by_it = req.mean(1)  # [I, R, R]
    rate_it = dl.sum((-1, -2)).mean(1) / (R * (R - 1))  # [I]
    return PolicyResult(
        name=name, policy=policy, theta=theta,
        comm_rate=float(dl.sum() / (E * R * (R - 1) * I)),
        comm_rate_rel_theta0=None,
        utility_mean=mean.tolist(), utility_std=std.tolist(),
        utility_final=float(mean[-1]), utility_auc=float(mean.mean()),
        requests=req.sum(0).mean(0).tolist(),
        requests_per_iteration=req.sum((-1, -2)).mean(1).tolist(),
        comm_rate_per_iteration=rate_it.tolist(),
        requests_by_iteration=by_it.tolist(),
        confidence=confidence.detach().to("cpu", torch.float64).mean(1).tolist(),
    )


def _planned_policy(cfg: ChainGameConfig, objective, theta):
    """The sweep's policy: today's planner (measured if ``cfg.calibration``) or the calibrated one."""
    from torchcomm.staleness import CalibratedPlanner, MeasuredPolicy

    if cfg.calibrated:
        return CalibratedPlanner(objective, cfg.horizon, theta, num_particles=cfg.particles, alpha=cfg.alpha,
                                 noise_scale=cfg.noise_scale)
    kw = dict(objective=objective, horizon=cfg.horizon, theta=theta, num_particles=cfg.particles, alpha=cfg.alpha,
              noise_scale=cfg.noise_scale)
    if cfg.belief != "particles":
        kw["belief"] = cfg.belief
    policy = make_policy("planned", **kw)
    return MeasuredPolicy(policy, objective, cfg.alpha) if cfg.calibration else policy


def _calibration(cfg: ChainGameConfig, stats, rows: list, n: int) -> dict:
    """``sigma_calibration``: per θ row (trials ``k*n .. (k+1)*n - 1`` of the batch) and the report θ's."""
    from torchcomm.staleness import calibration_summary

    G = len(rows)
    per = {}
    for k, r in enumerate(rows):
        sel = torch.zeros(G * n, 1, 1, dtype=torch.bool)
        sel[k * n:(k + 1) * n] = True
        per[r.name] = calibration_summary(stats, select=sel.to(stats.n.device))
    nearest = min(rows, key=lambda r: abs(math.log(r.theta) - math.log(cfg.report_theta))
                  if r.theta > 0 and cfg.report_theta > 0 else (0.0 if r.theta == cfg.report_theta else math.inf))
    planner = "calibrated" if cfg.calibrated else f"today ({cfg.belief})"
    return {"planner": planner, "theta": nearest.theta, **per[nearest.name], "rows": per,
            "definition": "e = E_i[f^i | fresh q^j] - E_i[f^i | i's noiseless one-step prediction of q^j]; "
                          "z = e / sigma[i, j, t=1, tau=1] of the table decided the step the reply was requested; "
                          "tau = iterations since the copy in use was fresh"}


def _environment(cfg: ChainGameConfig) -> dict:
    return {"torch": torch.__version__, "device": cfg.device, "threads": torch.get_num_threads(),
            "cpu_count": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()}


def run_chain_game(cfg: ChainGameConfig | None = None, out=None, progress=None, *,
                   run_name: str | None = None) -> ChainGameResults:
    """Run the chain-game experiment; write the run folder if ``out`` is given.

    Args:
        cfg: the config (default: the full experiment).
        out: run folder (``config.json`` first, then results, figures, TensorBoard; see
            :func:`write_outputs`); ``None`` writes nothing.
        progress: ``None`` — a tqdm bar over iterations on a TTY, quiet otherwise;
            ``True`` / ``False`` — force on / off; or a tqdm-like object with ``update``.
        run_name: override the generated ``<experiment>_<scenario>_<hash>_<date>`` name.

    Returns:
        :class:`ChainGameResults`, the same numbers as ``out/results.json``.
    """
    cfg = cfg or ChainGameConfig()
    if not isinstance(cfg, ChainGameConfig):
        raise ConfigError(f"cfg: expected a ChainGameConfig, got {type(cfg).__name__}")

    device = check_device(cfg)
    name = run_name or _config.run_name(EXPERIMENT, cfg.scenario, cfg)
    # The shared run-folder runtime: a lock; a folder of another experiment or config refused
    # before anything is written; config.json first, results.json last.
    with open_run(None if out is None else Path(out), EXPERIMENT, cfg, run_name=name):
        results = _run(cfg, name, device, progress)
        if out is not None:
            write_outputs(results, out)
    return results


def _run(cfg: ChainGameConfig, name: str, device, progress) -> ChainGameResults:
    """The body of :func:`run_chain_game` (inside its open run folder)."""
    from sims.chain import initial_distributions, make_chain

    t_start = time.perf_counter()
    dtype = DTYPES[cfg.dtype]
    R, A, I, n = cfg.robots, cfg.actions, cfg.iterations, cfg.trials
    objective = make_chain(R, A)
    q0 = initial_distributions(n, R, A, kind=cfg.init, device=device, dtype=dtype,
                               generator=torch.Generator(device=device).manual_seed(subseed(cfg.seed, "q0")))
    beta = BetaSchedule(cfg.beta.beta0, cfg.beta.gamma, cfg.beta.beta_min)
    local_step = gradient_step(objective, cfg.alpha)
    channel = make_channel(cfg.channel, **({"loss": cfg.channel_loss} if cfg.channel == "bernoulli" else {}))
    runs = (1 if cfg.thetas else 0) + len(cfg.references)
    bar, owned = _progress(progress, total=I * runs)
    rows, timing = [], {"sweep_s": None, "sweep_iteration_s": [], "references_s": {}}
    calib = None
    try:
        if cfg.thetas:
            G = len(cfg.thetas)
            theta = torch.tensor(cfg.thetas, dtype=dtype, device=device).repeat_interleave(n).view(G * n, 1, 1)
            policy = _planned_policy(cfg, objective, theta)
            stamps, conf = [time.perf_counter()], []

            def tick(n, state, *_):
                conf.append(state.q.amax(-1))
                stamps.append(time.perf_counter())

            if bar is not None and hasattr(bar, "set_description"):
                bar.set_description(f"{EXPERIMENT} planned x{G} θ")
            res = run_team(objective, q0.repeat(G, 1, 1), policy, iterations=I, local_step=local_step,
                           beta_schedule=beta, horizon=cfg.horizon, channel=channel, callback=tick,
                           generator=torch.Generator(device=device).manual_seed(subseed(cfg.seed, "planned")), progress=bar)
            timing["sweep_s"] = stamps[-1] - stamps[0]
            timing["sweep_iteration_s"] = [b - a for a, b in zip(stamps[:-1], stamps[1:])]
            u = res.utility.view(I, G, n)
            rq = res.requests.view(I, G, n, R, R)
            dl = res.delivered.view(I, G, n, R, R)
            cf = torch.stack(conf).view(I, G, n, R)
            for k, t in enumerate(cfg.thetas):
                rows.append(_rows_from(f"planned_theta={_theta_label(t)}", "planned", float(t),
                                       u[:, k], rq[:, k], dl[:, k], cf[:, k], R))
            if hasattr(policy, "stats"):
                calib = _calibration(cfg, policy.stats(res.final.comm), rows[-G:], n)
        for ref in cfg.references:
            kw = {"p": cfg.random_p} if ref == "random" else {}
            policy = make_policy(ref, **kw)
            if bar is not None and hasattr(bar, "set_description"):
                bar.set_description(f"{EXPERIMENT} {ref}")
            t0, conf = time.perf_counter(), []
            res = run_team(objective, q0, policy, iterations=I, local_step=local_step, beta_schedule=beta,
                           horizon=cfg.horizon, channel=channel, progress=bar,
                           callback=lambda n, state, *_: conf.append(state.q.amax(-1)),
                           generator=torch.Generator(device=device).manual_seed(subseed(cfg.seed, ref)))
            timing["references_s"][ref] = time.perf_counter() - t0
            label = f"random_p={cfg.random_p:g}" if ref == "random" else ref
            rows.append(_rows_from(label, ref, None, res.utility, res.requests, res.delivered, torch.stack(conf), R))
    finally:
        if owned and bar is not None:
            bar.close()
    timing["total_s"] = time.perf_counter() - t_start
    base = next((r for r in rows if r.theta == 0.0), None)
    for r in rows:
        if base is not None and base.comm_rate > 0:
            r.comm_rate_rel_theta0 = r.comm_rate / base.comm_rate
    return ChainGameResults(name, cfg, rows, timing, _environment(cfg), sigma_calibration=calib)


# ----------------------------------------------------------------------------- claims


def _first_reach(curve: Sequence[float], level: float) -> int | None:
    """1-based iteration where ``curve`` first reaches ``level`` (None if never)."""
    return next((n + 1 for n, v in enumerate(curve) if v >= level), None)


def claims(results: ChainGameResults, *, target_cut: float = 0.75, most: float = 0.9,
           confident: float = 0.9, time_budget_s: float = 60.0) -> list:
    """Evaluate the DESIGN §3 A claims on measured results.

    Args:
        results: a run.
        target_cut: the communication cut to look at (the θ with ``comm_rate_rel_theta0``
            nearest ``1 - target_cut`` among θ > 0).
        most: "keeps most of the utility" means final ``E[g]`` ratio ``>= most``.
        confident: a robot has converged when the mean of ``max_k q^i[k]`` reaches this.
        time_budget_s: the sweep-time target.

    Returns:
        a list of ``{"id", "claim", "holds", "numbers"}`` dicts (``holds`` is a bool, or
        None when the run lacks the rows to decide).
    """
    out = []
    R = results.config.robots
    sweep = results.sweep
    far = [(i, j) for i in range(R) for j in range(R) if abs(i - j) > 1]
    worst = max((r.requests[i][j] for r in sweep for i, j in far), default=0.0)
    out.append({"id": "non_neighbours_zero", "claim": "non-neighbours never request each other (|i-j| > 1: exactly 0)",
                "holds": worst == 0.0, "numbers": {"max_non_neighbour_requests": worst, "rows": len(sweep)}})

    rep = results.report_row()
    if rep is not None and R >= 3:
        M = rep.requests
        ends = [M[1][0], M[R - 2][R - 1]]  # the end robots asked by their single neighbour
        mids = [M[i][j] for i in range(R) for j in range(1, R - 1) if abs(i - j) == 1]
        ref = next((r for r in results.rows if r.policy == "all-to-all"), rep)
        conv = [_first_reach([c[i] for c in ref.confidence], confident) for i in range(R)]
        end_c = [conv[0], conv[-1]]
        mid_c = conv[1:-1]
        slower = None if None in conv else (sum(end_c) / 2 > sum(mid_c) / len(mid_c))
        nb_pos = all(M[i][j] > 0 for i in range(R) for j in range(R) if abs(i - j) == 1)
        out.append({"id": "neighbours_ends_asked_more",
                    "claim": "requests go to neighbours; end robots, which converge slower, are asked more",
                    "holds": bool(nb_pos and sum(ends) / 2 > sum(mids) / len(mids) and slower is not False),
                    "numbers": {"theta": rep.theta, "end_asked_per_neighbour": sum(ends) / 2,
                                "middle_asked_per_neighbour": sum(mids) / len(mids),
                                "asked_total_by_robot": [sum(M[i][j] for i in range(R)) for j in range(R)],
                                "asks_total_by_robot": [sum(M[i]) for i in range(R)],
                                "convergence_policy": ref.name, "convergence_level": confident,
                                "iteration_converged_by_robot": conv, "ends_converge_slower": slower}})
        half = len(rep.requests_per_iteration) // 2
        per = {}
        for r in sweep:
            e, l = sum(r.requests_per_iteration[:half]), sum(r.requests_per_iteration[half:])
            per[_theta_label(r.theta)] = {"early": e, "late": l}
        e, l = per[_theta_label(rep.theta)]["early"], per[_theta_label(rep.theta)]["late"]
        out.append({"id": "fewer_late", "claim": "fewer requests in the second half of the iterations than the first",
                    "holds": l < e, "numbers": {"theta": rep.theta, "early": e, "late": l, "per_theta": per,
                                                 "all_theta_hold": all(v["late"] < v["early"] for v in per.values()
                                                                       if v["early"] > 0)}})
    base = next((r for r in sweep if r.theta == 0.0), None)
    cands = [r for r in sweep if r.theta and r.comm_rate_rel_theta0 is not None]
    if base is not None and cands:
        r = min(cands, key=lambda r: abs(r.comm_rate_rel_theta0 - (1 - target_cut)))
        fr = r.utility_final / base.utility_final if base.utility_final else None
        ar = r.utility_auc / base.utility_auc if base.utility_auc else None
        out.append({"id": "cut_keeps_utility",
                    "claim": f"a θ that cuts communication by ~{100 * target_cut:.0f}% keeps most (>= {100 * most:.0f}%) "
                             "of the θ = 0 final utility",
                    "holds": fr is not None and fr >= most,
                    "numbers": {"theta": r.theta, "comm_rate": r.comm_rate, "comm_cut": 1 - r.comm_rate_rel_theta0,
                                "utility_final": r.utility_final, "utility_final_theta0": base.utility_final,
                                "utility_final_ratio": fr, "utility_auc": r.utility_auc,
                                "utility_auc_theta0": base.utility_auc, "utility_auc_ratio": ar}})
    if results.timing.get("sweep_s") is not None:
        cfg = results.config
        full = cfg.trials >= 100 and cfg.iterations >= 100
        out.append({"id": "sweep_time", "claim": f"the sweep runs in under {time_budget_s:g} s",
                    "holds": results.timing["sweep_s"] < time_budget_s,
                    "numbers": {"sweep_s": results.timing["sweep_s"], "total_s": results.timing["total_s"],
                                "trials": cfg.trials, "thetas": len(cfg.thetas), "iterations": cfg.iterations,
                                "full_size": full}})
    return out


# ----------------------------------------------------------------------------- outputs


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f}%"


def _label(r: PolicyResult) -> str:
    name = f"θ={_theta_label(r.theta)}" if r.policy == "planned" else r.name
    rel = "" if r.comm_rate_rel_theta0 is None else f", {_pct(r.comm_rate_rel_theta0)} of θ=0"
    return f"{name}: comm {_pct(r.comm_rate)}{rel}"


def plot_utility(results: ChainGameResults, *, band: bool = False):
    """``E_q[g]`` vs iteration per θ and reference, comm rates in the legend: a ``Figure``."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 5), dpi=100)
    ax = fig.add_subplot()
    sweep = results.sweep
    cmap = colormaps["viridis"]
    styles = {"all-to-all": ("black", "--"), "random": ("tab:red", ":"), "none": ("tab:gray", "-.")}
    for k, r in enumerate(results.rows):
        x = range(1, len(r.utility_mean) + 1)
        if r.policy == "planned":
            color, ls = cmap(k / max(1, len(sweep) - 1) * 0.9), "-"
        else:
            color, ls = styles.get(r.policy, ("tab:blue", "--"))
        ax.plot(x, r.utility_mean, color=color, ls=ls, lw=1.5, label=_label(r))
        if band:
            lo = [m - s for m, s in zip(r.utility_mean, r.utility_std)]
            hi = [m + s for m, s in zip(r.utility_mean, r.utility_std)]
            ax.fill_between(x, lo, hi, color=color, alpha=0.1)
    cfg = results.config
    ax.axhline(cfg.robots - 1, color="k", lw=0.5)
    ax.set_xlabel("iteration")
    ax.set_ylabel(r"expected global utility $E_q[g]$")
    ax.set_title(f"Chain game, R={cfg.robots}, A={cfg.actions}, planned(T={cfg.horizon}), "
                 f"{cfg.trials} trials", fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_requests(results: ChainGameResults, row: PolicyResult | None = None):
    """Heat map of the mean request counts per trial (requester x replier): a ``Figure``."""
    row = row or results.report_row() or results.rows[0]
    return _log.matrix_figure(row.requests, title=f"requests per trial, {_label(row)}")


def plot_calibration(summaries: dict, *, title: str = ""):
    """Calibration by staleness τ: std of ``z = e / σ`` and the share ``|e| <= σ``, one line per
    summary (``{label: calibration_summary(...)}``), with the target bands of issue #9: a ``Figure``."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), dpi=100)
    a1, a2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for k, (label, sm) in enumerate(summaries.items()):
        color = colormaps["viridis"](k / max(1, len(summaries) - 1) * 0.9)
        bt = [b for b in sm["by_tau"] if b["n"] > 0]
        zs = [(b["tau"], b["z_std"]) for b in bt if b["z_std"] is not None]
        if zs:
            a1.plot(*zip(*zs), marker="o", color=color, label=f"{label} (all: {sm['z_std']:.2f})" if sm["z_std"] else label)
        a2.plot([b["tau"] for b in bt], [b["coverage_1sigma"] for b in bt], marker="o", color=color,
                label=f"{label} (all: {sm['coverage_1sigma']:.2f})")
    a1.axhspan(0.8, 1.25, color="tab:green", alpha=0.15)
    a2.axhspan(0.6, 0.76, color="tab:green", alpha=0.15)
    a1.set_yscale("log")
    a1.set_xlabel("staleness τ of the reply (iterations)")
    a1.set_ylabel("std of z = e / σ (σ > 0)")
    a2.set_xlabel("staleness τ of the reply (iterations)")
    a2.set_ylabel("share of replies with |e| ≤ σ")
    a2.set_ylim(0, 1)
    for a in (a1, a2):
        a.grid(alpha=0.3)
        a.legend(fontsize=6)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def plot_requests_per_iteration(results: ChainGameResults):
    """Mean requests per trial at each iteration, per θ: a ``Figure``."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 4), dpi=100)
    ax = fig.add_subplot()
    sweep = results.sweep
    for k, r in enumerate(sweep):
        ax.plot(range(1, len(r.requests_per_iteration) + 1), r.requests_per_iteration,
                color=colormaps["viridis"](k / max(1, len(sweep) - 1) * 0.9), label=f"θ={_theta_label(r.theta)}")
    R = results.config.robots
    ax.set_ylim(-0.2, R * (R - 1) + 0.2)
    ax.set_xlabel("iteration")
    ax.set_ylabel("requests per trial")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _md_matrix(m: Sequence[Sequence[float]]) -> list:
    R = len(m)
    lines = ["| i \\ j | " + " | ".join(str(j) for j in range(R)) + " | row sum |",
             "|---" * (R + 2) + "|"]
    for i, row in enumerate(m):
        lines.append(f"| **{i}** | " + " | ".join(f"{x:.2f}" for x in row) + f" | {sum(row):.2f} |")
    lines.append("| col sum | " + " | ".join(f"{sum(m[i][j] for i in range(R)):.2f}" for j in range(R)) + " | |")
    return lines


def requests_markdown(results: ChainGameResults) -> str:
    """Markdown tables of the request matrices (report θ first, then every row)."""
    cfg = results.config
    lines = [f"# Chain game: requests per trial ({results.run_name})", "",
             f"Mean number of requests per trial over {cfg.iterations} iterations and {cfg.trials} trials; "
             "row i = requesting robot, column j = replying robot.", ""]
    report = results.report_row()
    ordered = ([report] if report else []) + [r for r in results.rows if r is not report]
    for r in ordered:
        lines += [f"## {r.name} — comm rate {_pct(r.comm_rate)}, {_pct(r.comm_rate_rel_theta0)} of θ = 0", ""]
        lines += _md_matrix(r.requests) + [""]
    return "\n".join(lines)


def write_outputs(results: ChainGameResults, out, *, tensorboard: bool = True, figures: bool = True) -> Path:
    """Write a run folder: ``config.json``, ``results.json``, ``results.csv``, ``requests.md``,
    ``utility.png``, ``requests.png``, ``requests_per_iteration.png`` and TensorBoard runs
    ``tb/<row name>/`` (one per θ / reference: curves, request-matrix image, hparams) plus
    ``tb/summary/`` (the figures as images).

    Returns:
        the run folder.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = results.config
    if not (out / "config.json").exists():  # a run folder has it from the start
        _config.save_config(cfg, out / "config.json", experiment=EXPERIMENT, run_name=results.run_name)
    (out / "results.json").unlink(missing_ok=True)  # written last: a folder without it is unfinished
    _log.write_csv(out / "results.csv", results.summary_rows())
    _log.write_text(out / "requests.md", requests_markdown(results))
    figs = {}
    if figures or tensorboard:
        figs = {"utility": plot_utility(results), "requests": plot_requests(results),
                "requests_per_iteration": plot_requests_per_iteration(results)}
        if results.sigma_calibration is not None:
            sc = results.sigma_calibration
            figs["calibration"] = plot_calibration(
                {name: v for name, v in sc["rows"].items() if v["n"] > 0},
                title=f"Chain game, {sc['planner']}: z = e / σ at delivered replies")
    if figures:
        _log.write_figures(out, figs)
    if tensorboard:
        _write_tensorboard(results, out / "tb", figs)
    _log.write_json(out / "results.json", results.to_dict())
    return out


def _write_tensorboard(results: ChainGameResults, logdir: Path, figs: dict) -> None:
    cfg = results.config
    R = cfg.robots
    hp = _config.to_dict(cfg)
    for r in results.rows:
        w = _log.open_writer(logdir / r.name)
        try:
            _log.log_curve(w, "utility/mean", r.utility_mean)
            _log.log_curve(w, "utility/std", r.utility_std)
            _log.log_curve(w, "comm/rate", r.comm_rate_per_iteration)
            _log.log_curve(w, "comm/requests_per_iteration", r.requests_per_iteration)
            for i in range(R):
                for j in range(R):
                    if i != j:
                        _log.log_curve(w, f"comm/requests/{i}_{j}", [m[i][j] for m in r.requests_by_iteration])
            its = results.timing["sweep_iteration_s"] if r.policy == "planned" else []
            _log.log_curve(w, "time/iteration_s", its)
            run_s = results.timing["sweep_s"] if r.policy == "planned" else results.timing["references_s"].get(r.policy)
            if run_s is not None:
                w.add_scalar("time/run_s", run_s, 0)
            fig = _log.matrix_figure(r.requests, title=f"requests per trial, {_label(r)}")
            _log.log_figure(w, "requests/matrix", fig)
            sc = (results.sigma_calibration or {}).get("rows", {}).get(r.name)
            if sc is not None:
                for key in ("z_std", "z_rms", "coverage_1sigma", "share_sigma0_e_nonzero", "n"):
                    if sc.get(key) is not None:
                        w.add_scalar(f"calibration/{key}", sc[key], 0)
                for b in sc["by_tau"]:
                    if b["z_std"] is not None:
                        w.add_scalar("calibration/z_std_by_tau", b["z_std"], b["tau"])
                    w.add_scalar("calibration/coverage_1sigma_by_tau", b["coverage_1sigma"], b["tau"])
            metrics = {"utility/final": r.utility_final, "utility/auc": r.utility_auc, "comm/rate_overall": r.comm_rate}
            if r.comm_rate_rel_theta0 is not None:
                metrics["comm/rate_rel_theta0"] = r.comm_rate_rel_theta0
            _log.log_hparams(w, {**hp, "policy": r.policy, "theta": -1.0 if r.theta is None else r.theta,
                                 "run_name": results.run_name}, metrics)
        finally:
            w.close()
    if figs:
        w = _log.open_writer(logdir / "summary")
        try:
            for k, fig in figs.items():
                _log.log_figure(w, f"figures/{k}", fig)
        finally:
            w.close()
