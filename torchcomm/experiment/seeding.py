"""The one seeding scheme of every experiment: hashed sub-seeds.

Seeds (the one scheme of every experiment): every random stream of a run takes
``subseed(seed, stream, *parts)``, a SHA-256 hash of the base seed and the stream's name
(``"q0"``, ``"search"``, ``"policy/random"``, ``"world/7"``): streams of neighbouring base
seeds never coincide (unlike ``seed + k``), and adding a stream, a scenario or a trial moves
no other stream. What a stream draws for is named, never positioned: a per-trial stream is
keyed by the trial's index (``subseed(seed, "world", t)``), a scenario's by its name
(``subseed(seed, "policy", name)``). A batched stream of trials (one generator for a whole
batch) is keyed by the batch's first trial, :func:`batch_subseed`: a sweep chunk holding
trials ``o .. o + m - 1`` of a point (``trial_offset = o``) draws its per-trial environment
(worlds, initial distributions) exactly as the whole run does, and its batched draws from
streams of its own; offset 0 is the plain run. The environment seed of the paper protocol
(``paper_seed``) is the environment's identity, not a stream: it is kept as it is.
"""

from __future__ import annotations

import hashlib

__all__ = ["SEED_SCHEME", "subseed", "batch_subseed", "require_seed_scheme", "seed_scheme_of"]

#: The seeding scheme of this code, written into every new ``config.json`` (``"seeds"``): the
#: hashed sub-seeds of :func:`subseed` (commit 6e6cc27; before it some experiments added offsets
#: to the seed, ``seed + t``).
SEED_SCHEME = "hashed/1"
#: experiment -> the seeding scheme its checkpoints need (:func:`require_seed_scheme`)
_SEED_SCHEMES: dict = {}


def require_seed_scheme(experiment: str, scheme: str = SEED_SCHEME) -> None:
    """Declare that ``experiment``'s numbers depend on the seeding scheme: a run folder of it
    whose ``config.json`` names another scheme (or none: written before the hashed sub-seeds)
    is refused before anything is written, so checkpoints of two schemes are never merged
    under the same config hash. (The chain game's streams were hashed before the scheme had a
    name, so its old folders stay valid; information gathering and the budget experiment
    declare it.) Also part of the sweep hash of such an experiment."""
    _SEED_SCHEMES[experiment] = scheme


def seed_scheme_of(experiment: str) -> str | None:
    """The scheme declared by :func:`require_seed_scheme` for ``experiment`` (or ``None``)."""
    return _SEED_SCHEMES.get(experiment)


def subseed(seed: int, stream: str, *parts) -> int:
    """The seed of one random stream of a run: a hash of the base seed and the stream's name.

    Streams of runs with different base seeds never coincide (unlike ``seed + k``), and
    adding a stream does not move the others. ``parts`` extend the name, joined with ``/``:
    ``subseed(s, "world", 3) == subseed(s, "world/3")``. With no ``parts`` it is identical to
    the former ``torchcomm.experiment.chain_game.subseed``.

    Args:
        seed: the run's base seed.
        stream: the stream's name (``"q0"``, ``"planned"``, ``"world"``).
        *parts: more of the name (a trial index, a scenario name, a round).

    Returns:
        an int in ``[0, 2**63)`` (a valid ``torch.Generator.manual_seed``).

    Example:
        >>> subseed(0, "q0") == subseed(0, "q0") != subseed(1, "q0")
        True
        >>> 0 <= subseed(7, "planned") < 2**63
        True
        >>> subseed(0, "world", 3) == subseed(0, "world/3") != subseed(0, "world", 4)
        True
    """
    name = "/".join([str(stream), *(str(p) for p in parts)])
    digest = hashlib.sha256(f"{seed}:{name}".encode()).digest()
    return int.from_bytes(digest[:8], "little") & (2**63 - 1)


def batch_subseed(seed: int, stream: str, *parts, offset: int = 0) -> int:
    """The seed of a stream that one generator draws for a whole batch of trials, the batch
    starting at trial ``offset`` of the run (a sweep chunk's ``trial_offset``).

    ``offset = 0`` (a plain run, a sweep's first chunk) is ``subseed(seed, stream, *parts)``;
    any other offset adds ``"offset", offset`` to the name, so the chunks of a sweep draw
    from distinct streams (a batch's draws depend on its size: a chunk cannot replay the
    whole run's batched draws, only its per-trial ones).

    Example:
        >>> batch_subseed(0, "search") == subseed(0, "search")
        True
        >>> batch_subseed(0, "search", offset=2) == subseed(0, "search", "offset", 2)
        True
    """
    if not isinstance(offset, int) or isinstance(offset, bool) or offset < 0:
        raise ValueError(f"offset: expected an int >= 0, got {offset!r}")
    return subseed(seed, stream, *parts) if offset == 0 else subseed(seed, stream, *parts, "offset", offset)
