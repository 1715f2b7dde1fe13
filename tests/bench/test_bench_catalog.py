"""The sequences known by name: the datasets' own folder names, short names, close-match hints."""

import pytest

from d2gslam_warp.bench.catalog import BONN, TUM_DYNAMIC, entries, find
from d2gslam_warp.bench.suite import BUILTIN
from d2gslam_warp.errors import InputError


def test_names_and_urls_follow_the_datasets_layout():
    e = find("tum", "fr3/walking_xyz")
    assert e.folder == "rgbd_dataset_freiburg3_walking_xyz" and e.config == "tum"
    assert e.url() == "https://cvg.cit.tum.de/rgbd/dataset/freiburg3/rgbd_dataset_freiburg3_walking_xyz.tgz"
    assert e.url("http://127.0.0.1:9/m/") == "http://127.0.0.1:9/m/freiburg3/rgbd_dataset_freiburg3_walking_xyz.tgz"
    b = find("bonn", "balloon")
    assert b.url() == "https://www.ipb.uni-bonn.de/html/projects/rgbd_dynamic2019/rgbd_bonn_balloon.zip"
    assert b.config == "bonn" and b.folder == "rgbd_bonn_balloon"


@pytest.mark.parametrize("name", ["rgbd_dataset_freiburg3_walking_xyz", "fr3/walking_xyz", "freiburg3/walking_xyz",
                                  "walking_xyz", "/fr3/walking_xyz/"])
def test_every_spelling_finds_one_sequence(name):
    assert find("tum", name).folder == "rgbd_dataset_freiburg3_walking_xyz"


def test_the_catalogue_holds_every_suite_sequence_once():
    folders = [e.folder for e in entries()]
    assert len(folders) == len(set(folders))
    assert len([e for e in entries() if e.dataset == "bonn"]) == len(BONN) == 26
    assert [find(d, s).short for d, s in BUILTIN["tum-dynamic"]] == [f"fr3/{n}" for n in TUM_DYNAMIC]
    assert len(BUILTIN["bonn"]) == 22  # the paper's Tables I and II


@pytest.mark.parametrize("dataset, name, needle", [
    ("tum", "fr3/walking_xzy", "did you mean fr3/walking_xyz"),
    ("tum", "xyz", "several cameras have it; say which: fr1/xyz, fr2/xyz"),
    ("bonn", "ballon", "did you mean balloon"),
    ("kitti", "00", "must be 'tum' or 'bonn'")])
def test_unknown_names_are_refused_with_a_hint(dataset, name, needle):
    with pytest.raises(InputError, match=needle.replace("(", r"\(")):
        find(dataset, name)
