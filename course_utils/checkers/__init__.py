"""Exercise checkers, one module per notebook, all built on :mod:`~course_utils.checkers.base`.

The notebooks' exercise cells import them: ``setup`` (notebook 00, which also shows
``base.checked`` itself), ``spaces`` (01), ``envs`` (02), ``models`` (03), ``training`` (04),
``evaluation`` (05), ``scaling`` (06), ``multimodal`` (07) and ``ppo`` (08). How every checker
is called, and how it falls back to the reference, is said once, in ``base``.
"""
