"""Processes only: pinning to cores, the worker pool, compile claims and lane hand-offs
between the workers of one run. Above the host loop; below the API."""
