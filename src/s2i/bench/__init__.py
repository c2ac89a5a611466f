"""The paper's policy experiment (section IV): methods as dataset transforms, BC-RNN training
through robomimic and a state-based Diffusion Policy on absolute actions, rollouts in robosuite
1.5, resumable profiles, and the paper's tables.

Modules: :mod:`~s2i.bench.methods` (Original, S2I and its ablations, L2D (oracle), AWE, PUBC),
:mod:`~s2i.bench.awe` and :mod:`~s2i.bench.pubc` (the baselines' algorithms),
:mod:`~s2i.bench.policies` (BC-RNN), :mod:`~s2i.bench.diffusion` (Diffusion Policy),
:mod:`~s2i.bench.absolute` (absolute-action data and controller),
:mod:`~s2i.bench.rollout` (fixed start states, success),
:mod:`~s2i.bench.protocol` (profiles, cells, resuming), :mod:`~s2i.bench.cost` (what a profile costs),
:mod:`~s2i.bench.tables` (CSV, JSON,
Markdown, plot). Heavy dependencies (torch, robomimic, diffusers, robosuite) are imported only where used.
"""
