"""Python side of headmotion: dataset, SUHMo models, training, evaluation and export.

One file per role: ``data`` (extraction, cleaning, normalisation, splits, windows), ``models``
(generators, discriminators, reference inference), ``losses``, ``train``, ``evaluate`` (with
``metrics``), ``export`` (weights for the Rust crates) and ``fixtures`` (Rust parity files).
The contract with the Rust side is ``docs/SPEC.md``.
"""
