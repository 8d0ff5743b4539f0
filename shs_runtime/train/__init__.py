"""Training of the SHS-143 dual policy by imitation of the bracing controller (DAgger).

`shs-train --out DIR` (the ``train`` extra: torch 2.13.0, CPU) collects episodes in the lockstep
sim in parallel processes, the bracing controller labelling every visited state, fits the two
256-256-128 ELU actors, and exports a bundle through `policies.export.write_bundle`
(docs/training.md). Only this package imports torch, and only in `model` (and what imports it:
`dagger`, `cli`): the collection workers (`collect`, `regions`, `episode`) never do.
"""
