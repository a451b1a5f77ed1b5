"""Python side of headmotion: dataset, SUHMo models, training, evaluation and export.

One module per role (``docs/conventions.md`` lists them; ``python scripts/import_graph.py`` shows who
imports whom): the dataset (``landmarks``, ``extract``, ``data``), the semantic state (``state``,
``slow_layer``, ``slow``), the models (``model_config``, ``generators``, ``stream``, ``discriminators``,
``reference``, ``prng``; ``models`` re-exports them for scripts), training (``losses``, ``train`` with
``train_config``, ``validation``, ``warm_start``, ``horizon``, ``devices``), evaluation (``evaluate`` with
``eval_inputs``, ``metrics``, ``encoder``, ``procedural``, ``tier_c``, ``ladder``, ``longeval``,
``long_report``), ``export`` (weights for the Rust crates) and ``fixtures`` (Rust parity files).
The contract with the Rust side is ``docs/SPEC.md``.
"""
