# pre-commit install  (then every commit runs these on the files it touches)
# The same checks as .ci/run, at the same versions; `pre-commit run --all-files` runs them all.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff-check
        args: [--fix]
      - id: ruff-format
  - repo: https://github.com/pre-commit/pre-commit-hooks
    rev: v5.0.0
    hooks:
      - id: end-of-file-fixer
      - id: trailing-whitespace
      - id: check-yaml
      - id: check-toml
      - id: check-added-large-files
        args: [--maxkb=2000]  # the committed model and figures are below this
  - repo: local
    hooks:
      # pyright needs the project's own environment (numpy, gymnasium, ... stubs): run the venv's
      - id: pyright
        name: pyright (basic, [tool.pyright] in pyproject.toml)
        entry: .venv/bin/pyright --pythonpath .venv/bin/python
        language: system
        types: [python]
        pass_filenames: false
