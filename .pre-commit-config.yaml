# pre-commit install   (CONTRIBUTING.md): the same checks as .ci/run, with the venv's own
# pinned ruff and mypy (the `lint` extra), so that a hook and CI never disagree.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types: [python]
      - id: typecheck
        name: mypy over core, scenario and bus
        entry: .ci/typecheck
        language: system
        pass_filenames: false
        files: ^(core|scenario|bus)/.*\.py$
