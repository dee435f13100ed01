"""Golden hashes of the learners after the paper (cq, loc) on two agents, and of every learner
that takes n agents on a three-agent map: recorded once, as tests/test_golden.py's, and not
edited when the code changes (a hash that changes is a bug or a decision to change the
science, and then it is a new test). The two-agent cq and loc hashes were recorded on the
code before the learners took n agents; its results were the same bit for bit. GOLDEN is
AVX-512's, AT_LEVEL another level's where it differs (as in tests/test_golden.py)."""

import pytest

from test_golden import EPISODES, SEEDS, digest, expected
from twoobserve_jax.api import run_experiment

# name -> (map, learner, params, max_steps)
CASES = {
    "cq": ("tunnel_to_goal", "cq", {}, None),
    "cq isr noise prior": ("isr", "cq", {"reward_noise": 0.5, "learn_prior": "on"}, None),
    "loc": ("isr", "loc", {}, None),
    "il 3 agents": ("tunnel_to_goal_3", "il", {}, 2_000),
    "js 3 agents": ("tunnel_to_goal_3", "js", {}, 2_000),
    "cq 3 agents": ("tunnel_to_goal_3", "cq", {}, 2_000),
    "loc 4 agents": ("four_robot", "loc", {}, 2_000),
    # recorded when 2observe took n agents (its two-agent hashes in test_golden.py unchanged)
    "mmdp 3 agents": ("tunnel_to_goal_3", "mmdp", {}, 2_000),
    "loc 3 agents": ("tunnel_to_goal_3", "loc", {}, 2_000),
    "2observe 3 agents": ("tunnel_to_goal_3", "2observe", {}, 2_000),
    "2observe 4 agents keep onehot": ("tunnel_to_goal_4", "2observe",
                                      {"fallback": "keep", "features": "onehot"}, 2_000),
    "2observe 3 agents baseline network": ("tunnel_to_goal_3", "2observe",
                                           {"gla_feedback": "return_baseline",
                                            "gla_network": "2-1"}, 2_000),
}

GOLDEN = {
    'cq': '9b005e87f1a040540036e419e02c6c79e10a2ae16a31bdb045eb54030e215efb',
    'cq isr noise prior': '947b9c18b49d32a9deb3350b6f638157af0ebbfba8336227ce89e9ebd1de68ef',
    'loc': '683b1fc1bd671222891760cd1fe276ae619b0f98120797866ac395acc998d91e',
    'il 3 agents': 'ddbdea3b16cbcad07a2416b0a7a58c3c5be7c54473f45ab8d33236ba3ebf5aa4',
    'js 3 agents': 'b49cae2ca58944b27cc19d379142f26e9992e38c44adfa37faed204bfcb8e1f6',
    'cq 3 agents': '7d240de72199539d5c2ec63ec7ae54f952f050515f8e44c1bdc2840af0911657',
    'loc 4 agents': '9e296c9b90bfa4902a88dee5bf47d9c91f75c8e5601a3aa1c40cd917940fbcd7',
    'mmdp 3 agents': 'f695bb14b012702324f67dbd2205e6f188c7e5f62939b5cad9e3e6285de27f64',
    'loc 3 agents': '22e7c68e7cf1296f3ab3a606168b0f3cddadfb40e9354b7b574b125efe3e958b',
    '2observe 3 agents': '5ab6a33f5afae3d054ab96bc5a8bb5af01b44243937b00af69236c9f6dbf9e86',
    '2observe 4 agents keep onehot':
        '0e5a5bd2732d3dd0e5c8bc13e66026ab6f89d0f73300429c80059fc9ed2b4c40',
    '2observe 3 agents baseline network':
        'ebdd4bb8cc4868481220e380abe1adb7af0fe91622ad7c2c4927d93993ae2884',
}

# Without FMA (SSE4_2, AVX), recorded with scripts/golden_hashes.py: where they differ.
NO_FMA = {
    'cq isr noise prior': '44c8cab56f68dcd0eef974e1d55c0ce75eceb809135da56683c9b0001c0afbb3',
    'loc': '82d01a6decca71eb629ab45cd3e654f65dcab7cdb135052e0c85a86ffb99be84',
    'il 3 agents': 'e5a505529d0e22cc8dd16b65248d1302f6811e1a24c922ef7faed9b5139416f9',
    'cq 3 agents': 'ac261463dc548eedc99cd68bef0b49f2ed82cd5a7babc1aa38e79bf15150cf03',
    'loc 4 agents': 'b5ce80330ac9c78b398fd0a7f31b0a900dfc92752c87351c6b1cd3a298a8a803',
    'mmdp 3 agents': '826872aab0fde796c16ed3457fac318e82696e17fd2e63bb12ccd9e50ec6f1bd',
    'loc 3 agents': 'b8cc869e1abecaa049d4476981bd30d7dd10ed93d377062c133a9fe856079a46',
    '2observe 3 agents': '23d4d28bca9c42c47985a5d8a334dd0f94708889bd05241e1f73a71a083c7871',
    '2observe 4 agents keep onehot':
        '270bc9651dde790915f582948b0c3e84dd2a116b538cfc82f0b9585c3cdff553',
    '2observe 3 agents baseline network':
        '8ed076f8fba5ecaf5d3beefd5816e94684b827fefd00a24d0d86edf80dc17bf6',
}
# With FMA, AVX2 and AVX-512 fuse a different product of the return baseline's running mean
# (value * seen + scale * return_sum, learners/delayed.py).
AVX2 = {
    '2observe 3 agents baseline network':
        '1ff687bfc8a2e74f708ca0bef47a58de36fc8cc434ebd13781732f69cbeed58b',
}
AT_LEVEL = {"AVX512": {}, "AVX2": AVX2, "AVX": NO_FMA, "SSE4_2": NO_FMA}


def run_case(name: str) -> str:
    map_name, learner, params, max_steps = CASES[name]
    result = run_experiment(map_name, learner, seeds=SEEDS, episodes=EPISODES, params=params,
                            max_steps=max_steps, save_tables=True)
    return digest(result.metrics, result.learned)


@pytest.mark.parametrize("name", list(CASES))
def test_golden_hash(name):
    assert run_case(name) == expected(name, GOLDEN, AT_LEVEL)
