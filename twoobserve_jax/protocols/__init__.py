"""Protocols on top of the API: the paper's experiments and the suite of every learner on
every bundled map, each writing its own named files; ``common`` holds what both share
(counts, jobs in worker processes, each job's record for going on after a crash).
"""
