"""Processes: how a run uses several cores, and nothing else.

``pool`` is the one scheduler: jobs go to pinned worker processes, each taking the next job
when it is free, and a worker's death is raised at once; ``worker`` is a worker process's
entry point; ``cores`` the one pinning of a process to a core; ``claims`` the compiler the
workers of one run share, so that each executable is compiled once; ``handoff`` lets a worker
that has run out of work take half a busy worker's live lanes; ``split`` runs one experiment
as one job per shard and joins the shards' results. Imports the run side, the
files and the layers below; the API and the protocols build on it.
"""
