# Git hooks: `pip install -e '.[dev]'` (or `bash deploy/run.sh lint` once, for the tools), then
# `pre-commit install`. The hooks run the tools of the project's environment (.venv), the same
# versions and settings as `bash deploy/run.sh lint` and .ci/run (pyproject.toml).
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --fix --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format --force-exclude
        language: system
        types_or: [python, pyi]
      - id: import-layers
        name: the import layers (tests/test_layers.py)
        entry: .venv/bin/python -m pytest -q -p no:cacheprovider tests/test_layers.py
        language: system
        pass_filenames: false
        types: [python]
      - id: mypy
        name: mypy
        entry: .venv/bin/mypy
        language: system
        pass_filenames: false
        types: [python]
