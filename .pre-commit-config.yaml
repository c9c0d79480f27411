# pre-commit install  (then each commit runs ruff's lint, with fixes, and its formatter on the staged files,
# as .ci/run checks them; the rules are in pyproject.toml [tool.ruff])
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.8
    hooks:
      - id: ruff-check
        args: [--fix]
      - id: ruff-format
  - repo: https://github.com/pre-commit/pre-commit-hooks
    rev: v5.0.0
    hooks:
      - id: check-yaml
