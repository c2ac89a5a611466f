"""The evaluation harness of s2i, apart from the product: the simulated mixed-quality data
(:mod:`s2i_eval.sim`), the paper's policy benchmark (:mod:`s2i_eval.bench`), the simulated user
of the labels benchmark (:mod:`s2i_eval.simuser`) and the seeded synthetic datasets of the tests
(:mod:`s2i_eval.testing`).

It uses the product (``s2i``) like any user would; the product never imports it. Its commands
join the ``s2i`` command line as ``s2i sim`` and ``s2i bench`` through the ``s2i.commands``
entry point group (:mod:`s2i_eval.cli`).
"""
