"""The multi-node path: a two-node Ray cluster in this machine (ray.cluster_utils.Cluster, a
head and a worker node of one CPU each), joined by its address as a user joins a real one;
extract --ray ADDRESS gives the plain run's dataset, with actors on both nodes."""
import os

import cv2
import pytest
from conftest import FIXTURES
from support.videos import moving_photo_frames, write_video

if os.environ.get("SMASHG_REQUIRE_RAY"):
    import ray  # noqa: F401
else:
    pytest.importorskip("ray")

from test_ray import assert_same_dataset, extract  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    import ray
    from ray.cluster_utils import Cluster

    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    c.add_node(num_cpus=1)
    c.wait_for_nodes()
    yield c
    ray.shutdown()
    c.shutdown()


def test_extract_on_a_two_node_cluster_equals_the_plain_run(cluster, tmp_path):
    import ray

    frames = moving_photo_frames(cv2.imread(str(FIXTURES / "handSrc.jpg")), 8)
    for k in range(2):
        (tmp_path / "in" / "ok").mkdir(parents=True, exist_ok=True)
        write_video(tmp_path / "in" / "ok" / f"v{k}.mp4", frames if k % 2 else [cv2.flip(f, 1) for f in frames])
    extract(tmp_path / "in", "--out", tmp_path / "plain", "--backend", "mediapipe-lite")
    # two actors of one CPU each on nodes of one CPU each: one actor on each node
    extract(tmp_path / "in", "--out", tmp_path / "ray", "--backend", "mediapipe-lite", "--ray", cluster.address, "--workers", "2")
    assert_same_dataset(tmp_path / "plain", tmp_path / "ray")
    assert not ray.is_initialized()  # the command joined the cluster for its run and left it
    assert len([n for n in cluster.list_all_nodes()]) == 2
