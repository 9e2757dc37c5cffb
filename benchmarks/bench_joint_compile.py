"""The joint coverage kernel eager against torch.compile(fullgraph=True) (inductor), one thread.

    python benchmarks/bench_joint_compile.py 64     # R (K = 10, D = 200, the planner benchmark's case)

Prints the compile time, the largest difference of the outputs and the CPU time per call of
both, interleaved over 10 rounds.
"""
import os
os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", "1")
import torch, time, sys
torch.set_num_threads(1)
sys.path.insert(0, os.path.dirname(__file__))
from bench_planner import make_case
from torchcomm.functional.objectives import coverage_conditional_influence as J
R=int(sys.argv[1])
obj, cover, views, parts = make_case(R, 1, torch.device('cpu'))
c = obj.prepare(cover, dtype=views.dtype)[0]; w = obj.weights
cj = torch.compile(J, fullgraph=True)
t=time.perf_counter()
with torch.no_grad():
    out = cj(views, c, w)
print('compile s', round(time.perf_counter()-t,1), flush=True)
ref = J(views, c, w)
print('max diff', max((a-b).abs().max().item() for a,b in zip(out, ref)))
def inter(fns, rounds):
    best = {k: 1e9 for k in fns}
    for k,f in fns.items(): f()
    for _ in range(rounds):
        for k,f in fns.items():
            t=time.process_time(); f(); best[k]=min(best[k], time.process_time()-t)
    return {k: round(v*1e3,2) for k,v in best.items()}
with torch.no_grad():
    print(open('/proc/loadavg').read().split()[:3], R, inter({'eager': lambda: J(views, c, w), 'compiled': lambda: cj(views, c, w)}, 10))
