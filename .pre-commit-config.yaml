# The checks CI runs on the product package, before each commit: `pip install pre-commit && pre-commit install`.
# Local hooks: they use the ruff and mypy of the environment (`make install` puts both in .venv).
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check (src/s2i)
        entry: ruff check src/s2i
        language: system
        pass_filenames: false
        types: [python]
      - id: ruff-format
        name: ruff format --check (src/s2i)
        entry: ruff format --check src/s2i
        language: system
        pass_filenames: false
        types: [python]
      - id: mypy
        name: mypy (src/s2i)
        entry: mypy
        language: system
        pass_filenames: false
        types: [python]
