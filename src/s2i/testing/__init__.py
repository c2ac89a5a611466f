"""Seeded synthetic data for tests, examples and smoke runs (no simulator): tiny datasets in every
supported format (:mod:`s2i.testing.datasets`) and mixed-quality demos with per-step ground truth
(:mod:`s2i.testing.demos`). Nothing in the pipeline uses them."""
