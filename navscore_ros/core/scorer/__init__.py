"""The learned scorer (paper §3.2): nine independent networks over a frozen planner's context.

Modules: ``model`` (ScorerConfig, the nine networks as one grouped computation), ``loss`` (focal BCE +
squared error, masked), ``compose`` (the EPDMS formula over predictions, deterministic argmax),
``exact`` (the components decidable at t0, computed from a scene's t0 view), ``memory`` (the last deployed
pick and the predecessor rule), ``runtime`` (PoolScorer: a pool in, a Selection out),
``dataset`` (sharded, self-validating training/evaluation sets: pools + rungs, labeled),
``executors`` (local process pool and Ray for the dataset builder), ``files`` (repo paths, JSON without
NaN), ``train`` (training with realised-EPDMS checkpoint selection), ``evaluate`` (realised EPDMS of the
planner's own pick, the scorer's pick and best-of-N on consecutive scenes), ``experiment`` (the paper's
tables on our scenes). See docs/SCORER.md.
"""
