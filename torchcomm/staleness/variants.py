"""The named versions and ablations of the calibrated belief (:class:`~torchcomm.staleness.CalibratedPlanner` keywords).

Each row is a dict of :class:`~torchcomm.staleness.CalibratedPlanner` keyword arguments
(``docs/belief_calibration.md`` §2, §6, §10); the information-gathering experiment's ``belief``
field and the chain game's ``calibrated_variant`` take the names.
"""

from __future__ import annotations

__all__ = ["CALIBRATED_VARIANTS", "CALIBRATED_BELIEFS"]

#: Issue #9's calibrated belief (:class:`CalibratedPlanner`, keyword arguments) and its
#: ablations, one part off each (``docs/belief_calibration.md``). ``calibrated``: the second
#: version — the staleness curve learned from the replies, the noise scale fitted by moments, the
#: never-heard prior with a learned scale, exponential forgetting; ``calibrated_v1``: the first
#: version (a candidate-change hazard times a change size, the noise by the mean of z², the raw
#: prior, no forgetting: the constructor's defaults); ``calibrated_first_contact``: every part
#: plus the first-contact rule (the rule is the experiment's, not the planner's);
#: ``calibrated_budget`` / ``particles_budget``: the calibrated belief / today's particles
#: (never-heard teammates first, within the budget) under a per-step request budget of 20%;
#: ``calibrated_budget_first_contact``: the calibrated belief, never-heard teammates first.
CALIBRATED_VARIANTS = {
    "calibrated": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95),
    "calibrated_no_change": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95, change=False),
    "calibrated_no_fit": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95, fit_noise=False),
    "calibrated_no_prior": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95, prior=False),
    "calibrated_no_prior_scale": dict(staleness="curve", noise_fit="moment", prior_scale=False, forget=0.95),
    "calibrated_no_forget": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=1.0),
    "calibrated_hazard": dict(staleness="hazard", noise_fit="moment", prior_scale=True, forget=0.95),
    "calibrated_first_contact": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95),
    "calibrated_v1": dict(),
    # per-step request budgets instead of the θ rule (DESIGN §6; torchcomm.staleness.budget): every
    # requester asks 20% of its teammates per iteration (the experiment's target traffic), those of
    # largest accumulated σ; no θ calibration (run with a fixed planned_theta / greedy_theta)
    "calibrated_budget": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95, budget_share=0.2),
    "calibrated_budget_first_contact": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95,
                                            budget_share=0.2, unheard_sigma=1.0),
    "particles_budget": dict(change=False, fit_noise=False, prior=False, budget_share=0.2, unheard_sigma=1.0),
    # session 15, §10.7: the same total traffic front-loaded (a budget decaying linearly from 2b to 0
    # over the run's N = 50 iterations, the experiment's default 400 robot-iterations / 8 robots; the
    # shape fixed before any run), and a floor on the never-heard prior (at least the median of the
    # observer's σ² over its teammates at the same node). The floor changes only the σ that is
    # measured where unheard_sigma overrides the plan's never-heard nodes (the _early and _early_floor rows
    # decide alike; _first_contact_floor decides as calibrated_budget_first_contact); without it (the last row)
    # the floored prior alone must bring never-heard teammates into the budget.
    "calibrated_budget_first_contact_early": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95,
                                                  budget_share=0.2, unheard_sigma=1.0, budget_iterations=50),
    "calibrated_budget_first_contact_early_floor": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                        forget=0.95, budget_share=0.2, unheard_sigma=1.0,
                                                        budget_iterations=50, unheard_floor=0.5),
    # half as front-loaded (w from 1.5 b to 0.5 b; never 0): a candidate picked or not on the calibration seeds
    "calibrated_budget_first_contact_early_half": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                       forget=0.95, budget_share=0.2, unheard_sigma=1.0,
                                                       budget_iterations=50, budget_front=0.5),
    "calibrated_budget_first_contact_floor": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95,
                                                  budget_share=0.2, unheard_sigma=1.0, unheard_floor=0.5),
    "calibrated_budget_floor": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95,
                                    budget_share=0.2, unheard_floor=0.5),
    # a floor rate per pair for the θ rule (exploration): no pair whose copy can move E[f^i] goes
    # unheard for more than 10 iterations (10% of the traffic, half the 20% target: a choice made
    # before any run, not tuned); θ is calibrated as for the others
    "calibrated_floor": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95, max_age=10),
    "particles_floor": dict(change=False, fit_noise=False, prior=False, unheard_sigma=1.0, max_age=10),
    # session 16, §11 (issue #9, deliver 4): no first-contact rule — the never-heard prior is the mean
    # squared move of the observer's utility over the teammate's reachable plans (random walks from its
    # start within its budget; torchcomm.staleness.prior). The experiment passes the walks (prior_walks)
    # for rows with a prior_kind; without walks (the chain game) the row is the calibrated_budget one.
    # "reach": the observer at its own reachable plans too; "current": at its current candidates.
    "calibrated_budget_reach": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95,
                                    budget_share=0.2, prior_kind="reach"),
    "calibrated_budget_current": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95,
                                      budget_share=0.2, prior_kind="current"),
    # the never-heard copy is the teammate's start plan (known to all at iteration 0): a copy of staleness
    # age + t like any other, its pair factor shrunk towards the reachable relative prior (0 if isolated)
    "calibrated_budget_stale": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95,
                                    budget_share=0.2, prior_kind="reach", unheard_model="stale"),
    # the same with direct paths to reachable targets as the reachable plans (walks diffuse around the start)
    "calibrated_budget_stale_paths": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95,
                                          budget_share=0.2, prior_kind="reach", unheard_model="stale",
                                          prior_plans="paths"),
    # the observer at its current candidates and q^i (what a reply's move e is measured with), the teammate
    # at its direct paths / random walks
    "calibrated_budget_stale_current_paths": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                  forget=0.95, budget_share=0.2, prior_kind="current",
                                                  unheard_model="stale", prior_plans="paths"),
    # "current", except an observer whose current candidates nobody can move (still its start): its reachable plans
    "calibrated_budget_stale_current_or_reach_paths": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                           forget=0.95, budget_share=0.2,
                                                           prior_kind="current_or_reach", unheard_model="stale",
                                                           prior_plans="paths"),
    # the prior factor c_i learned from the first replies only (what the prior predicts), which then stay out
    # of the staleness curve (a first reply is not a staleness move: it replaces the start plan)
    "calibrated_budget_stale_first": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95,
                                          budget_share=0.2, prior_kind="current_or_reach", unheard_model="stale",
                                          prior_plans="paths", prior_fit="first"),
    # the same with the teammates' best solo plans under random views (what a teammate plans, not where it can go)
    "calibrated_budget_stale_first_solo": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95,
                                               budget_share=0.2, prior_kind="current_or_reach", unheard_model="stale",
                                               prior_plans="solo", prior_fit="first"),
    "calibrated_budget_stale_current": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95,
                                            budget_share=0.2, prior_kind="current", unheard_model="stale"),
    # ablation: first contact kept (within the budget), the belief's own σ with the reachable prior and the stale
    # model (the σ that is measured and reported; the plan's never-heard nodes are unheard_sigma)
    "calibrated_budget_first_contact_reach": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                  forget=0.95, budget_share=0.2, unheard_sigma=1.0,
                                                  prior_kind="current_or_reach", unheard_model="stale",
                                                  prior_plans="paths"),
    # ablation: the same without the reachable walks (the mean-cover prior m0² of calibrated_budget)
    "calibrated_budget_stale_meancover": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95,
                                              budget_share=0.2, unheard_model="stale"),
    # session 17, helper-33 (§13): the never-heard plan set closer to what teammates choose, as
    # calibrated_budget_stale_first otherwise. "all_paths": every direct path (one per vertex within the
    # budget, exact moments, no sampling: σ⁰ = 0 iff no plan within the budget touches the observer's disks);
    # "learned": a Bernoulli cover model per observer, P(cover d) by the disk's distance / budget (10 bins),
    # fitted from the heard teammates' copies (the real plans received); every direct path before any reply
    "calibrated_budget_stale_first_allpaths": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                   forget=0.95, budget_share=0.2, prior_kind="current_or_reach",
                                                   unheard_model="stale", prior_plans="all_paths", prior_fit="first"),
    "calibrated_budget_stale_first_learned": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                  forget=0.95, budget_share=0.2, prior_kind="current_or_reach",
                                                  unheard_model="stale", prior_plans="learned", prior_fit="first"),
    # ablation: first contact kept, the σ measured with every direct path (do the σ⁰ = 0 first replies go?)
    "calibrated_budget_first_contact_allpaths": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                     forget=0.95, budget_share=0.2, unheard_sigma=1.0,
                                                     prior_kind="current_or_reach", unheard_model="stale",
                                                     prior_plans="all_paths"),
    # the learned cover model with §11's 64 sampled direct paths before any reply (an observer that has heard
    # nobody decides as calibrated_budget_stale_first); added after the paper evaluation of the two rows above
    # had shown their early deficit (§13.5), chosen on the calibration seeds
    "calibrated_budget_stale_first_learned_paths": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                        forget=0.95, budget_share=0.2, prior_kind="current_or_reach",
                                                        unheard_model="stale", prior_plans="learned_paths",
                                                        prior_fit="first"),
    # session 17, helper-34 (docs/belief_horizon.md): calibrated_budget_stale_first with the staleness curve
    # fitted within pairs (curve_fit="pair": each reply weighted by its pair factor, the ratio estimator of
    # e² = s_ij g_i(τ); the pooled curve is flattened by which pairs the planner leaves unasked), and/or
    # with the first replies feeding the curve at their true staleness (prior_fit="first_curve": the stale
    # model prices a never-heard copy by that curve)
    "calibrated_budget_stale_first_pair": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95,
                                               budget_share=0.2, prior_kind="current_or_reach", unheard_model="stale",
                                               prior_plans="paths", prior_fit="first", curve_fit="pair"),
    "calibrated_budget_stale_first_curve": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95,
                                                budget_share=0.2, prior_kind="current_or_reach", unheard_model="stale",
                                                prior_plans="paths", prior_fit="first_curve"),
    "calibrated_budget_stale_first_curve_pair": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                     forget=0.95, budget_share=0.2, prior_kind="current_or_reach",
                                                     unheard_model="stale", prior_plans="paths",
                                                     prior_fit="first_curve", curve_fit="pair"),
    # session 17, helper-36 (docs/belief_combined.md): both of today's fixes together — helper-33's learned
    # Bernoulli cover model for the never-heard / relative prior (prior_plans="learned") and helper-34's
    # staleness curve fitted within pairs (curve_fit="pair"); the pair curve's factors s_ij shrink towards
    # the learned prior's s⁰. Decided on after both default-seed evaluations had been read, so evaluated on
    # the fresh seed set seed=2000 (docs/belief_combined.md)
    "calibrated_budget_stale_first_learned_pair": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                       forget=0.95, budget_share=0.2,
                                                       prior_kind="current_or_reach", unheard_model="stale",
                                                       prior_plans="learned", prior_fit="first", curve_fit="pair"),
    # session 17, helper-38 (docs/belief_outliers.md): calibrated_budget_stale_first_learned with the staleness
    # curve's λ pseudo-replies at the never-heard prior c_i σ⁰² instead of 0 (curve_prior="prior"): under
    # prior_fit="first" an observer's curve is empty until its first *later* reply, so a just-heard copy had a
    # staleness term of exactly 0 and σ = κ σ̃ (~1e-4); those replies carried 74% of Σ z² on the calibration seeds
    "calibrated_budget_stale_first_learned_curveprior": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                             forget=0.95, budget_share=0.2,
                                                             prior_kind="current_or_reach", unheard_model="stale",
                                                             prior_plans="learned", prior_fit="first",
                                                             curve_prior="prior"),
    # the other fix of the empty curve: the first replies feed the curve at their true staleness (helper-34's
    # prior_fit="first_curve") with the learned prior; added after the curveprior evaluation; calibration seeds only
    # (z_std 0.58, planned − planned −1.59 ± 0.41 at 400: not evaluated, docs/belief_outliers.md §5.1)
    "calibrated_budget_stale_first_learned_firstcurve": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                             forget=0.95, budget_share=0.2,
                                                             prior_kind="current_or_reach", unheard_model="stale",
                                                             prior_plans="learned", prior_fit="first_curve"),
    # session 17, helper-38 (docs/belief_outliers.md §4): the default with the moment noise fit's pair
    # pseudo-replies at the observer's pooled mean σ̃² (noise_fit="moment_pool"): one reply with σ̃ ~ 1e-9 no
    # longer sets κ² ~ 1e13 (calibration seeds: largest σ 3.6e3 -> 0.84, decisions unchanged); not evaluated
    "calibrated_budget_stale_first_learned_kpool": dict(staleness="curve", noise_fit="moment_pool", prior_scale=True,
                                                        forget=0.95, budget_share=0.2, prior_kind="current_or_reach",
                                                        unheard_model="stale", prior_plans="learned",
                                                        prior_fit="first"),
    # session 17, helper-37 (docs/belief_learned_early.md): calibrated_budget_stale_first_learned with the learned
    # cover rates as a posterior around the direct paths' rates (one plan's weight; evaluated on seed 4000: no
    # fix of the early deficit, −0.43 ± 0.21 at 400), and with each teammate's direct paths rescaled to the heard
    # plans' size (calibration seeds only, never evaluated)
    "calibrated_budget_stale_first_learned_prior1": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                         forget=0.95, budget_share=0.2, prior_kind="current_or_reach",
                                                         unheard_model="stale", prior_plans="learned_prior",
                                                         prior_fit="first"),
    "calibrated_budget_stale_first_learned_scaled": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                         forget=0.95, budget_share=0.2, prior_kind="current_or_reach",
                                                         unheard_model="stale", prior_plans="learned_scaled",
                                                         prior_fit="first"),
    # session 17, helper-39 (docs/belief_justheard.md): calibrated_budget_stale_first_learned with the staleness
    # curve's λ pseudo-replies at the level the observer's own first replies showed, shrunk towards 0 with λ
    # (curve_prior="first", learn.first_level): a just-heard copy's staleness term is no longer exactly 0 once
    # the observer has measured a first reply. Calibration seeds: z_std 0.74, planned − planned −1.26 ± 0.72 at
    # 400, like curveprior: the first replies' level is at the prior's (median S/P 1.24), not below it
    "calibrated_budget_stale_first_learned_curvefirst": dict(staleness="curve", noise_fit="moment", prior_scale=True,
                                                             forget=0.95, budget_share=0.2,
                                                             prior_kind="current_or_reach", unheard_model="stale",
                                                             prior_plans="learned", prior_fit="first",
                                                             curve_prior="first"),
}
#: The names of :data:`CALIBRATED_VARIANTS`.
CALIBRATED_BELIEFS = tuple(CALIBRATED_VARIANTS)
