"""``python -m modex_policies.train``: behaviour-cloning pre-training (MoDex-BC).

The trainer lives in :mod:`modex_policies.modex.train`; this module is the short CLI name.
"""

from modex_policies.modex.train import main

if __name__ == "__main__":
    raise SystemExit(main())
