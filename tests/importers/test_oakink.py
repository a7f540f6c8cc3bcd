"""OakInk-Shape: hand_param.pkl (48 axis-angle, wrist tsl) on bbox-centred meshes, intents, md5
split, virtual objects; malicious and malformed files rejected naming file, record and field."""
import json
import os

import numpy as np
import pyarrow.parquet as pq
import pytest
import trimesh

from schemas import ingest as layout
from stages.ingest.sources.oakink import split_of
from tests.importers import fixtures

GRASP = "shape/oakink_shape_v2/mug/C90001/0000000001"
RECORD = "mug/C90001/0000000001"


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    base = tmp_path_factory.mktemp("oakink")
    root = fixtures.write_oakink(base / "OakInk")
    return fixtures.run_ingest(base / "store", f"oakink:{root}"), root


def test_grasps_become_unlabelled_mano_samples_with_intents(imported):
    art, _ = imported
    samples = pq.read_table(art / layout.SAMPLES_TABLE).to_pylist()
    assert len(samples) == 4 and {s["hand_model"] for s in samples} == {"mano"}
    assert {s["pool"] for s in samples} == {"unlabelled"}
    assert {s["label"] for s in samples} == {layout.UNLABELLED}
    intents = {s["sample_id"]: json.loads(s["hand_pose_json"])["source_record"]["intent"] for s in samples}
    assert intents == {"oakink-mug-C90001-0000000001": "use", "oakink-mug-C90001-0000000002": "hold",
                       "oakink-mug-C90001-0000000003-V90001": "handover", "oakink-knife-K90002-0000000001": "liftup"}
    objects = {o["object_id"]: o for o in pq.read_table(art / layout.OBJECTS_TABLE).to_pylist()}
    assert set(objects) == {"oakink-C90001", "oakink-V90001", "oakink-K90002"}
    assert all(o["split"] == split_of(o["object_id"][len("oakink-"):]) for o in objects.values())
    sources = json.loads((art / "objects/sources.json").read_text())
    assert sources["oakink-V90001"]["virtual"] is True and sources["oakink-C90001"]["obj_id"] == "C90001"
    assert sources["oakink-C90001"]["mesh_file"] == "shape/OakInkObjectsV2/obj_C90001/align/obj_C90001.obj"


def test_axis_angle_pose_and_wrist_translation_are_read_as_oakink_means_them(imported):
    art, _ = imported
    written = {"oakink-mug-C90001-0000000001": 0, "oakink-mug-C90001-0000000002": 1,
               "oakink-mug-C90001-0000000003-V90001": 2, "oakink-knife-K90002-0000000001": 3}
    for s in pq.read_table(art / layout.SAMPLES_TABLE).to_pylist():
        expected = fixtures.oakink_params(written[s["sample_id"]])
        pose = json.loads(s["hand_pose_json"])
        assert np.allclose(pose["global_orient"] + pose["hand_pose"], expected["pose"], atol=1e-6)
        keypoints = np.load(art / layout.KEYPOINTS.format(shard=s["shard"]))
        assert np.allclose(keypoints[s["row"], 0], expected["tsl"], atol=1e-5)   # tsl is the wrist


def test_meshes_are_bbox_centred(imported):
    art, _ = imported
    for obj in pq.read_table(art / layout.OBJECTS_TABLE).to_pylist():
        v = trimesh.load(art / obj["mesh"], process=False).vertices
        assert np.allclose((v.min(0) + v.max(0)) / 2, 0, atol=1e-6)


class RunsCommand:
    def __init__(self, flag):
        self.flag = flag

    def __reduce__(self):
        return (os.system, (f"touch {self.flag}",))


def _params(**change):
    def write(root):
        data = fixtures.oakink_params(0)
        for k, v in change.items():
            if v is None:
                del data[k]
            else:
                data[k] = v
        fixtures.dump_pickle(root / GRASP / "hand_param.pkl", data)
    return write


def _rename_category(root):
    (root / "shape/oakink_shape_v2/mug").rename(root / "shape/oakink_shape_v2/spaceship")


def _truncate(root):
    path = root / GRASP / "hand_param.pkl"
    path.write_bytes(path.read_bytes()[:60])


def _empty_mesh(root):
    (mesh,) = (root / "shape/OakInkObjectsV2/obj_C90001/align").glob("*.obj")
    mesh.write_text("# no geometry\n")


MALFORMED = {
    "missing key": (_params(shape=None), GRASP + "/hand_param.pkl", "shape"),
    "wrong shape": (_params(pose=np.zeros(45)), GRASP + "/hand_param.pkl", "pose"),
    "quaternion pose": (_params(pose=np.zeros((16, 4))), GRASP + "/hand_param.pkl", "pose"),
    "NaN": (_params(tsl=np.array([np.nan, 0, 0])), GRASP + "/hand_param.pkl", "tsl"),
    "wrist in millimetres": (_params(tsl=np.array([20.0, 0, 0])), GRASP + "/hand_param.pkl", "tsl"),
    "not a dict": (lambda root: fixtures.dump_pickle(root / GRASP / "hand_param.pkl", [1, 2]),
                   GRASP + "/hand_param.pkl", "pose"),
    "truncated file": (_truncate, GRASP + "/hand_param.pkl", "(pickle)"),
    "code in the pickle": (lambda root: fixtures.dump_pickle(root / GRASP / "hand_param.pkl",
                                                             {"pose": RunsCommand(root / "pwned")}),
                           GRASP + "/hand_param.pkl", "(pickle)"),
    "missing source.txt": (lambda root: (root / GRASP / "source.txt").unlink(), GRASP + "/source.txt", "source.txt"),
    "unknown intent": (lambda root: (root / GRASP / "source.txt").write_text(
                           "pass1/C90001_0009_0003/2021-10-04-15-40-37"),
                       GRASP + "/source.txt", "intent"),
    "object not in the table": (lambda root: (root / "shape/metaV2/object_id.json").write_text(
                                    json.dumps({"K90002": {"name": "obj_K90002"}})),
                                "shape/metaV2/object_id.json", "name"),
    "empty mesh": (_empty_mesh, "shape/OakInkObjectsV2/obj_C90001/align", "mesh"),
}
RECORDS = {"object not in the table": "C90001", "empty mesh": "C90001"}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_input_is_rejected_naming_file_record_and_field(tmp_path, case):
    mutate, file, field = MALFORMED[case]
    root = fixtures.write_oakink(tmp_path / "OakInk")
    mutate(root)
    message = fixtures.refused(tmp_path / "store", f"oakink:{root}")
    assert str(root / file) in message, message
    assert f"record {RECORDS.get(case, RECORD)}" in message and f"field {field!r}" in message, message
    assert not (root / "pwned").exists()


def test_unknown_category_is_rejected(tmp_path):
    root = fixtures.write_oakink(tmp_path / "OakInk")
    _rename_category(root)
    message = fixtures.refused(tmp_path / "store", f"oakink:{root}")
    assert "spaceship" in message and "field 'category'" in message and "hand_param.pkl" in message


def test_malicious_pickle_is_refused_naming_the_global(tmp_path):
    root = fixtures.write_oakink(tmp_path / "OakInk")
    fixtures.dump_pickle(root / GRASP / "hand_param.pkl", {"pose": RunsCommand(root / "pwned")})
    message = fixtures.refused_by_the_engine(tmp_path / "store", f"oakink:{root}")
    assert "posix.system" in message and not (root / "pwned").exists()
