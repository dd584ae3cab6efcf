"""The TCRL pretraining pipeline: replay data, agent, trainer and CLI that produce checkpoints.

The layout, from the command line down:

- :mod:`pretrain.__main__` (``python -m pretrain``) is the entry point; :mod:`pretrain.cli`
  parses its command line into a :class:`pretrain.config.Config` and runs the checks of
  :mod:`pretrain.preflight` (no torch before them, so ``--help`` answers at once).
- :mod:`pretrain.trainer` runs a training: env steps, updates, evaluations, the run's files
  (:mod:`pretrain.run_files`), the resume state (:mod:`pretrain.resume`), the loss read-backs
  (:mod:`pretrain.metrics`), bfloat16 (:mod:`pretrain.precision`) and the checkpoint.
- :mod:`pretrain.data` holds the replay data: the buffer, the batches it samples, the image
  augmentation; :mod:`pretrain.agent` updates the TCRL model, actor and critic from those
  batches (its losses compiled by :mod:`pretrain.compiled`).
- :mod:`pretrain.sweep` (``python -m pretrain.sweep``) runs many trainings on Ray.
"""
