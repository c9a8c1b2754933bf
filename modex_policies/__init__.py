"""The policy zoo of SeqGrasp: a method-neutral core and the MoDex methods.

Packages (one-way flow: env -> data -> policies -> benchmarks):

* ``core``: what every method shares: the :class:`~modex_policies.core.interface.Policy`
  interface (``reset``, ``act``, ``act_batch``) and the chunk queue of chunking policies, the
  method registry, the paper's evaluation protocol, checkpoint I/O, the normaliser, EMA and the
  behaviour-cloning training loop.
* ``modex``: MoDex-BC / MoDex: config and profiles, networks, diffusion scheduler, the policy,
  its BC pre-training CLI.

Short CLI names: ``python -m modex_policies.train`` and ``python -m modex_policies.evaluate``.
Importing this package registers the built-in methods (it imports no torch).
"""

from modex_policies.core.registry import Method, register_method

register_method(
    Method(
        "modex-bc",
        "modex_policies.modex.policy:ModexPolicy",
        display_name="MoDex-BC",
        description="DP3-style diffusion policy conditioned on OS and grasp history, "
        "behaviour cloning only",
    )
)
register_method(
    Method(
        "modex",
        "modex_policies.modex.policy:ModexPolicy",
        display_name="MoDex",
        description="MoDex-BC fine-tuned with DPPO on the paper's reward",
    )
)
register_method(
    Method(
        "expert",
        "modex_policies.privileged_expert:PrivilegedExpert",
        display_name="Expert (privileged)",
        needs_checkpoint=False,
        description="Algorithm 1's scripted expert reading the simulator: the ceiling row",
    )
)
