"""``python -m modex_policies.finetune``: DPPO fine-tuning of MoDex-BC into MoDex.

The trainer lives in :mod:`modex_policies.modex.finetune`; this module is the short CLI name.
"""

from modex_policies.modex.finetune import main

if __name__ == "__main__":
    raise SystemExit(main())
