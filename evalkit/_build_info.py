"""The commit evalkit was built from, written into the package when it is built.

In a source checkout both values are ``None`` (evalkit asks git instead,
:func:`evalkit.records.build_info`); ``pip install`` (a wheel) replaces this file with the
commit and whether the tree had uncommitted changes (``evalkit/_build_hook.py``).
"""

COMMIT: str | None = None
DIRTY: bool | None = None
