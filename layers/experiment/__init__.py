"""Scoring runs from the simulator's ground truth, experiments over controllers, reports and plots.

- :mod:`layers.experiment.trace`: a run's messages (a recording, or a run on ``MemoryBus``) as
  typed sequences by key: the one input of every score;
- :mod:`layers.experiment.score`: what the robot did against what each person truly wanted
  (seed 001, VI.C's tables and more), pure;
- :mod:`layers.experiment.belief`: the belief against the true state, per tick (log loss, top-1,
  the dialogue feature's confusions), pure;
- :mod:`layers.experiment.aggregate`: per-run summaries into means with Student's t intervals;
- :mod:`layers.experiment.tables`, :mod:`layers.experiment.plots`: markdown/CSV tables and PNGs;
- :mod:`layers.experiment.memory`: the whole system in one process on ``MemoryBus``;
- :mod:`layers.experiment.commands`: ``layers experiment waiter`` (controllers x seeds x worlds,
  on either bus) and ``layers report FILE.mcap`` (the same scoring, tables and plots of one run);
- :mod:`layers.experiment.hierarchy`: ``layers experiment hierarchy`` (seed 000's experiments: H-POMDP
  against the flat POMDP and the MDP).

Decision quality is scored from ``sim/truth/...`` and what the robot executed, never from the
robot's own belief.
"""
