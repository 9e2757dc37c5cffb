"""Lagrangian budget kernel on mixed-scale tables (never-heard teammates: sigma = 1 at the
no-reply node; heard ones ~1e-4, as in the Dec-MCTS budget runs): excess over the exact
optimum and gap of the dual bound, 30 vs 100 dual rounds. J = 4, T = 4 (exact affordable).

Usage: python benchmarks/bench_budget_mixed_scale.py   (results in docs/results_budget.md)
"""
import torch
torch.set_num_threads(1)
from torchcomm.functional.budget import plan_budget_lagrangian, plan_budget_exact
g=torch.Generator().manual_seed(0)
N,J,T=300,4,4
s=(torch.rand(N,J,T,T+1,generator=g,dtype=torch.float64)*1e-4).cumsum(-1); s[...,0]=0
unheard=torch.rand(N,J,generator=g)<0.3
t=torch.arange(1,T+1)[:,None]; tau=torch.arange(T+1)[None]
s=torch.where(unheard[...,None,None]&(tau==t), torch.ones_like(s), s)
for b in (1,2):
    bud=torch.full((N,T),b)
    ex=plan_budget_exact(s,bud)
    for it in (30,100):
        lg=plan_budget_lagrangian(s,bud,iterations=it)
        pos=ex.total_sigma>0
        exc=((lg.total_sigma-ex.total_sigma)/ex.total_sigma)[pos]
        gap=((lg.total_sigma-lg.lower_bound)/lg.total_sigma)[pos]
        lbg=((ex.total_sigma-lg.lower_bound)/ex.total_sigma)[pos]
        print(f"b={b} it={it}: excess mean {exc.mean():.2e} max {exc.max():.2e} optimal {(exc<=1e-9).double().mean():.3f} | gap mean {gap.mean():.2e} p90 {gap.quantile(.9):.2e} max {gap.max():.2e} | bound below opt max {lbg.max():.2e}")
