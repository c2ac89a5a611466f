"""The paper's policy experiment (section IV): methods as dataset transforms, BC-RNN training
through robomimic and a state-based Diffusion Policy on absolute actions, rollouts in robosuite
1.5, resumable profiles, and the paper's tables.

Modules: :mod:`~s2i_eval.bench.methods` (Original, S2I and its ablations, L2D (oracle), AWE, PUBC),
:mod:`~s2i_eval.bench.awe` and :mod:`~s2i_eval.bench.pubc` (the baselines' algorithms),
:mod:`~s2i_eval.bench.policies` (BC-RNN), :mod:`~s2i_eval.bench.diffusion` (Diffusion Policy),
:mod:`~s2i_eval.bench.absolute` (absolute-action data and controller),
:mod:`~s2i_eval.bench.rollout` (fixed start states, success),
:mod:`~s2i_eval.bench.protocol` (profiles, cells, resuming), :mod:`~s2i_eval.bench.cost` (what a profile costs),
:mod:`~s2i_eval.bench.tables` (CSV, JSON,
Markdown, plot). Heavy dependencies (torch, robomimic, diffusers, robosuite) are imported only where used.
"""
