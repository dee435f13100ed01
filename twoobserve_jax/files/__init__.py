"""Files: what the package writes and reads back.

``outputs`` says where outputs may go and writes them atomically under the user's umask,
never replacing a user's files; ``reading`` reads a command's input files and refuses a
damaged one by name; ``results`` owns result directories (save, load, merge of partial
results); ``checkpoint`` owns a run's checkpoint directory; ``leaves`` is the one save and
load of a pytree's leaves (a checkpoint's program state, a hand-off's lanes); ``sink`` makes
every metrics sink. NumPy only: no module here imports JAX, so reading a result loads none.
Imports the layers below (``shards``: the lane arithmetic), never the run side.
"""
