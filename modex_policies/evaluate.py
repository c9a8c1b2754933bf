"""``python -m modex_policies.evaluate``: the paper's evaluation protocol for any method of the zoo.

The runner lives in :mod:`modex_policies.core.evaluate`; this module is the short CLI name.
"""

from modex_policies.core.evaluate import main

if __name__ == "__main__":
    raise SystemExit(main())
