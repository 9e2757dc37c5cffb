"""The Gaussian table of this code against the one at the start of the session (commit 261787a).

Side by side in one process, interleaved rounds, CPU time, one thread: the old
``torchcomm/functional/gaussian.py`` is read from git (``git show 261787a:...``) and run with the
objective as it was then (``kernel_conditional`` + the frozen ``coverage_influence``); prints
the largest relative σ difference too.

    python benchmarks/bench_gaussian_vs_start.py 64,8 5     # R,T and rounds
"""

import importlib.util
import os
import subprocess
import sys
import tempfile
import time

import torch

torch.set_num_threads(1)
sys.path.insert(0, os.path.dirname(__file__))
from bench_planner import ALPHA, BETA, NOISE, make_case  # noqa: E402
from torchcomm._reference import coverage_influence_frozen  # noqa: E402
from torchcomm.functional import gaussian as NEW  # noqa: E402
from torchcomm.gaussian import point_covariance  # noqa: E402

_src = subprocess.run(["git", "show", "261787a:torchcomm/functional/gaussian.py"], capture_output=True, text=True,
                      check=True, cwd=os.path.dirname(__file__)).stdout
_path = os.path.join(tempfile.mkdtemp(), "old_gaussian.py")
with open(_path, "w") as f:
    f.write(_src)
spec = importlib.util.spec_from_file_location("old_gaussian", _path)
OLD = importlib.util.module_from_spec(spec)
spec.loader.exec_module(OLD)
class FrozenCoverage:
    """the Coverage objective as of the session start: separate conditional and frozen influence"""
    def __init__(self, obj): self.obj = obj
    def kernel_conditional(self, v, cover): return self.obj._conditional(v, cover)
    def kernel_influence(self, v, cover): return coverage_influence_frozen(v, cover, self.obj._w(cover))
def inter(fns, rounds):
    best = {k: 1e9 for k in fns}
    for k,f in fns.items(): f()
    for _ in range(rounds):
        for k,f in fns.items():
            t=time.process_time(); f(); best[k]=min(best[k], time.process_time()-t)
    return {k: round(v*1e3,1) for k,v in best.items()}
R,T = (int(x) for x in sys.argv[1].split(','))
obj, cover, views, parts = make_case(R, 1, torch.device('cpu'))
ctx = obj.prepare(cover, dtype=views.dtype)
betas = torch.full((T,), BETA)
cov = point_covariance(views)
cov = NEW.gaussian_table(views, cov, obj, ctx, ALPHA, betas, NOISE, T).advanced  # a non-zero belief
fo = FrozenCoverage(obj)
with torch.no_grad():
    a = OLD.gaussian_table(views, cov, fo, ctx, ALPHA, betas, NOISE, T); b = NEW.gaussian_table(views, cov, obj, ctx, ALPHA, betas, NOISE, T)
    print('max rel sigma diff', ((a.sigma-b.sigma).abs().max()/a.sigma.abs().max()).item(), 'adv', (a.advanced-b.advanced).abs().max().item())
    print(open('/proc/loadavg').read().split()[:3], R, T, inter({'old gaussian_table (session start)': lambda: OLD.gaussian_table(views, cov, fo, ctx, ALPHA, betas, NOISE, T),
      'new gaussian_table': lambda: NEW.gaussian_table(views, cov, obj, ctx, ALPHA, betas, NOISE, T)}, int(sys.argv[2])))
