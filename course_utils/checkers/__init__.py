"""Exercise checkers: one module per notebook topic, all built on :func:`base.checked`.

Every checker takes the learner's answer and returns the value the rest of the notebook
uses: the answer itself when it is right; otherwise (unfinished ``None``, or wrong) it prints
what is wrong with a hint and falls back to the reference solution, so one stuck learner is
never blocked for the rest of the notebook.
"""
