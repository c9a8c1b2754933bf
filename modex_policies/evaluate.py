"""``python -m modex_policies.evaluate``: the paper's evaluation protocol for any method of the zoo.

The command lives in :mod:`modex_policies.evaluation.cli`; this module is the short CLI name.
"""

from modex_policies.evaluation.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
