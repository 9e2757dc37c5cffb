"""Where the Gaussian belief and the particles part: σ of both as the noise grows.

For each noise scale ``s`` the σ table of every pair and node from the Gaussian belief
(Eq. 2 linearised along the prediction) is compared with the particle σ from P = 20,000
particles on the same views (sampling error of a std from P draws: ~1/sqrt(2P) = 0.5%).
Reported over the nodes whose particle σ exceeds 1e-9: the median and maximum relative
error, and the median ratio gaussian / particles (> 1: the linearisation overstates the
spread; the floor and the simplex bound the particles, not the Gaussian).

    python benchmarks/gaussian_vs_particles.py           # prints a markdown table
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from torchcomm.belief import point_belief, uncertainty_table  # noqa: E402
from torchcomm.gaussian import gaussian_table, point_covariance  # noqa: E402
from torchcomm.objectives import Chain, Coverage  # noqa: E402


def cases(seed=0):
    g = torch.Generator().manual_seed(seed)
    R, K, D = 6, 5, 20
    cov = Coverage(torch.rand(D, generator=g, dtype=torch.float64))
    cover = (torch.rand(R, K, D, generator=g) < 0.25).unsqueeze(0).expand(R, R, K, D)
    v = torch.rand(R, R, K, generator=g, dtype=torch.float64) + 0.05
    yield "coverage R=6 K=5 D=20, alpha=0.5 beta=0.2", cov, (cover,), v / v.sum(-1, keepdim=True), 0.5, 0.2
    c = Chain(4, 4)
    v = torch.rand(4, 4, 4, generator=g, dtype=torch.float64) + 0.05
    yield "chain R=4 A=4, alpha=0.5 beta=0.1", c, (), v / v.sum(-1, keepdim=True), 0.5, 0.1


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--particles", type=int, default=20_000)
    ap.add_argument("--horizon", type=int, default=4)
    ap.add_argument("--noise", default="0.003,0.01,0.03,0.1,0.3,1,3")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    T, P = args.horizon, args.particles
    print(f"<!-- {time.strftime('%Y-%m-%d %H:%M')} | `python benchmarks/gaussian_vs_particles.py "
          f"{' '.join(argv if argv is not None else sys.argv[1:])}` | P={P}, T={T}, float64 -->")
    print("| case | noise s | nodes | median rel. error | max rel. error | median gaussian/particles |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, obj, ctx, views, alpha, beta in cases():
        for s in (float(x) for x in args.noise.split(",")):
            ga = gaussian_table(views, point_covariance(views), obj, *ctx, alpha=alpha, betas=beta, noise_scale=s, horizon=T)
            pa = uncertainty_table(views, point_belief(views, P), obj, *ctx, alpha=alpha, betas=beta, noise_scale=s,
                                   horizon=T, generator=torch.Generator().manual_seed(1))
            big = pa.sigma > 1e-9
            rel = (ga.sigma - pa.sigma).abs()[big] / pa.sigma[big]
            ratio = (ga.sigma[big] / pa.sigma[big]).median()
            print(f"| {name} | {s:g} | {int(big.sum())} | {float(rel.median()):.2%} | {float(rel.max()):.2%} | {float(ratio):.3f} |",
                  flush=True)


if __name__ == "__main__":
    main()
