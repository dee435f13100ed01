"""Files: what the package writes and reads back, and the one merge of lanes' results.

``outputs`` says where outputs may go and writes them atomically under the user's umask,
never replacing a user's files; ``reading`` reads a command's input files and refuses a
damaged one by name; ``results`` owns result directories (save, load, merge of partial
results); ``checkpoint`` owns a run's checkpoint directory; ``shards`` owns which lanes a
shard runs and the one merge of per-lane arrays (metrics, evaluations, final learner state).
NumPy only at import: reading a result loads no JAX. Imports the layers below (``engine``
for the lane state's position), never the run side.
"""
