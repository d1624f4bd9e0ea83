from racing.agents.policy import SHIPPED_AGENT, SonarAgent
from racing.evaluation.rollout import EpisodeCap, evaluate


def test_shipped_agent_laps_the_dev_track():
    agent = SonarAgent.load(SHIPPED_AGENT)
    assert agent.metadata["env"]["observation"] == "sonar" and agent.num_rays == 19
    result, = evaluate(lambda: agent, ["meadow"], episodes=1, seed=0, cap=EpisodeCap(max_laps=1), workers=1,
                       progress=False)
    assert result.end == "lap_limit" and result.laps == 1, result
