"""The pure compiled work: lane state, one block, the wide and the serial chunk, and the
program that compiles them. Nothing here touches files or processes."""

from twoobserve_jax.engine.lanes import (BLOCK_STEPS, COUNTER_DTYPE, METRIC_NAMES, BlockOutput,
                                         LaneState, Position, check_x64, episode_rows_per_block,
                                         n_metrics)
from twoobserve_jax.engine.program import (CHUNK_SIZES, Program, blocks_per_call, chunk_sizes,
                                           default_program, make_program, plan_chunks,
                                           serial_blocks_per_call)

__all__ = ["BLOCK_STEPS", "CHUNK_SIZES", "COUNTER_DTYPE", "METRIC_NAMES", "BlockOutput",
           "LaneState", "Position", "Program", "blocks_per_call", "check_x64", "chunk_sizes",
           "default_program", "episode_rows_per_block", "make_program", "n_metrics", "plan_chunks",
           "serial_blocks_per_call"]
