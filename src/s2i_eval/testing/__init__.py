"""Seeded synthetic data for the tests and benchmarks (no simulator): tiny datasets in every
supported format (:mod:`s2i_eval.testing.datasets`) and mixed-quality demos with per-step ground
truth (:mod:`s2i_eval.testing.demos`). The product never uses them."""
