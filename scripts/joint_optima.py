"""The joint optima of the bundled maps with more than two agents, by an exact search without
the state bound, printed as the entries of ``world.search.KNOWN_JOINT_OPTIMA``.

    python scripts/joint_optima.py

The search takes minutes (four_robot: tens of millions of joint states); its results are kept
in the code so that ``twoobserve maps`` and a run's estimates answer at once.
"""

import time

from twoobserve_jax.world.dynamics import motion
from twoobserve_jax.world.gridmap import N_AGENT_MAPS
from twoobserve_jax.world.mapfile import load_map
from twoobserve_jax.world.search import joint_optimum, layout_digest


def main() -> None:
    for name in N_AGENT_MAPS:
        grid = load_map(name)
        begin = time.perf_counter()
        optimum = joint_optimum(motion(grid), max_states=10**12)
        print(f'    "{layout_digest(grid)}": {optimum},  # {name}, '
              f'searched in {time.perf_counter() - begin:.0f} s')


if __name__ == "__main__":
    main()
