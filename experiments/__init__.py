"""The research notebook: one study per subpackage, each with a README.md (question, command,
finding, date). Scripts run from the repository root as ``python -m experiments.<study>.<script>``;
what they share with the maintained benchmarks lives in the harness (``s2i_eval``). Index: README.md.
"""
