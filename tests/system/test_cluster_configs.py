"""The cluster-launcher configs are valid for the installed Ray (its own checks, no machines)."""

import copy
from pathlib import Path

import pytest
import yaml

CLUSTER = Path(__file__).resolve().parents[2] / "cluster"


@pytest.mark.parametrize("name", ["local.yaml", "aws.yaml"])
def test_launcher_config_passes_rays_validation(name):
    from ray.autoscaler._private.util import prepare_config, validate_config

    raw = yaml.safe_load((CLUSTER / name).read_text())
    config = prepare_config(copy.deepcopy(raw))  # what `ray up` does before it validates
    validate_config(config)
    # every node starts Ray through the scripts the cluster tests run, with the one token
    assert "/opt/uavbs/cluster/start-head.sh" in config["head_start_ray_commands"][-1]
    assert "/opt/uavbs/cluster/start-node.sh" in config["worker_start_ray_commands"][-1]
    assert config["file_mounts"]["~/.uavbs-cluster/auth_token"] == "~/.uavbs-cluster/auth_token"
    assert any("pip install torch==2.13.0" in c for c in config["setup_commands"])


def test_a_broken_launcher_config_is_caught():
    from ray.autoscaler._private.util import prepare_config, validate_config

    raw = yaml.safe_load((CLUSTER / "aws.yaml").read_text())
    raw["available_node_types"]["cpu_worker"]["max_wrokers"] = 8
    with pytest.raises(Exception, match="max_wrokers"):
        validate_config(prepare_config(raw))
