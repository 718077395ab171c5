# Checks on every commit: `pre-commit install` once (pre-commit comes with mwip[dev]).
# The hooks run the checkers of the project's own .venv (make lint installs them, pinned
# in pyproject.toml's `lint` extra), so a commit is checked by the versions CI runs.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --fix
        language: system
        types_or: [python, pyi]
        require_serial: true
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format
        language: system
        types_or: [python, pyi]
        require_serial: true
      - id: codespell
        name: codespell
        entry: .venv/bin/codespell
        language: system
        types_or: [python, markdown, toml, c]
        exclude: ^tests/data/
      - id: mypy
        name: mypy (the typed packages of make lint)
        entry: make --no-print-directory typecheck
        language: system
        types: [python]
        pass_filenames: false
