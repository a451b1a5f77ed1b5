"""The SUHMo models under one name, for scripts and notebooks (``from training import models``).

Each name is defined in the module of its role; the package itself imports those modules directly:

- ``training.model_config``: :class:`GenConfig`, the size presets :data:`PRESETS`, :class:`ModelConfigError`,
  the pair layout :func:`partner_index`, the constants ``N_COORDS``, ``STEP_IN``, ``FEAT``, ``KINDS``,
  ``VARIANTS``;
- ``training.generators``: :class:`Generator`, :class:`SuhmoRNN`, :class:`SuhmoTransformer`
  (:class:`Attention`, :class:`Block`, :func:`band_mask`), :func:`build_generator`, :func:`count_params`;
- ``training.stream``: the roll-out :class:`Stream`, :func:`check_origins`, the latent :class:`Latent` and
  the activity envelope :class:`Activity`;
- ``training.discriminators``: :class:`DConfig`, :data:`D_PRESETS`, :class:`FrameD`, :class:`WindowD`,
  :class:`JointWindowD`, :func:`sample_windows`, :func:`feature_stats`, :func:`face_shape`;
- ``training.reference``: the reference inference of SPEC.md section 6, :class:`NoiseSettings`,
  :func:`make_pair`, :class:`ReferenceAnimator`, :func:`generate`;
- ``training.prng``: :func:`splitmix64`, :func:`domain_keys`, :func:`latent_key`, :func:`latent_normals`;
- ``python -m training.preset_bench --bench``: the timing of the size presets.
"""
from __future__ import annotations

from training.discriminators import (  # noqa: F401
    D_IN, D_PRESETS, DConfig, FrameD, JointWindowD, WindowD, face_shape, feature_stats, sample_windows)
from training.model_config import (  # noqa: F401
    FEAT, KINDS, N_COORDS, PRESETS, STEP_IN, VARIANTS, GenConfig, ModelConfigError, partner_index)
from training.generators import (  # noqa: F401
    IO_BUFFERS, IO_KEYS, Attention, Block, Generator, SuhmoRNN, SuhmoTransformer, band_mask, build_generator,
    count_params)
from training.prng import domain_keys, latent_key, latent_normals, splitmix64  # noqa: F401
from training.reference import NoiseSettings, ReferenceAnimator, generate, make_pair  # noqa: F401
from training.stream import (  # noqa: F401
    ACTIVITY_DOMAIN, ACTIVITY_GAIN_RANGE, Activity, Latent, Stream, check_origins)
