"""The public RGB-D sequences ``d2gslam download`` and ``d2gslam suite`` know by name.

TUM RGB-D (Sturm et al., IROS 2012): ``https://cvg.cit.tum.de/rgbd/dataset/freiburgN/<folder>.tgz``,
each archive holding one folder ``<folder>/`` (``rgb/``, ``depth/``, ``rgb.txt``, ``depth.txt``,
``groundtruth.txt``, ``accelerometer.txt``). Bonn RGB-D Dynamic (Palazzolo et al., IROS 2019):
``https://www.ipb.uni-bonn.de/html/projects/rgbd_dynamic2019/<folder>.zip``, each holding
``<folder>/`` in the TUM layout. The folder names are kept on disk: the TUM reader tells the
camera from ``freiburgN`` in the name, and ``configs/bonn.yaml`` reads Bonn's.
"""

import difflib
from dataclasses import dataclass

from d2gslam_warp.errors import InputError

TUM_URL = "https://cvg.cit.tum.de/rgbd/dataset"
"""Server of the TUM RGB-D archives (``--base-url`` replaces it)."""
BONN_URL = "https://www.ipb.uni-bonn.de/html/projects/rgbd_dynamic2019"
"""Server of the Bonn RGB-D Dynamic archives (``--base-url`` replaces it)."""

TUM_DYNAMIC = ["walking_xyz", "walking_static", "walking_halfsphere", "walking_rpy", "sitting_static",
               "sitting_xyz", "sitting_halfsphere", "sitting_rpy"]
"""The fr3 sequences with people moving (the paper's Table III)."""
TUM_STATIC = {"freiburg1": ["xyz", "rpy", "desk", "desk2", "room", "360", "floor", "plant", "teddy"],
              "freiburg2": ["xyz", "rpy", "desk", "desk_with_person"],
              "freiburg3": ["long_office_household", "nostructure_texture_far", "structure_texture_far"]}
"""Static TUM sequences by camera (fr1/xyz, fr1/rpy, fr1/desk, fr2/xyz, fr3/long_office_household
are the paper's static table)."""
BONN = ["balloon", "balloon2", "balloon_tracking", "balloon_tracking2", "crowd", "crowd2", "crowd3",
        "kidnapping_box", "kidnapping_box2", "moving_nonobstructing_box", "moving_nonobstructing_box2",
        "moving_obstructing_box", "moving_obstructing_box2", "person_tracking", "person_tracking2",
        "placing_nonobstructing_box", "placing_nonobstructing_box2", "placing_nonobstructing_box3",
        "placing_obstructing_box", "removing_nonobstructing_box", "removing_nonobstructing_box2",
        "removing_obstructing_box", "synchronous", "synchronous2", "static", "static_close_far"]
"""Every sequence of the Bonn RGB-D Dynamic dataset."""


@dataclass(frozen=True)
class Entry:
    """One downloadable sequence.

    Attributes:
        dataset: ``tum`` or ``bonn``.
        folder: the dataset's own name, and the folder its archive unpacks to
            (``rgbd_dataset_freiburg3_walking_xyz``, ``rgbd_bonn_balloon``).
        short: the short name (``fr3/walking_xyz``, ``balloon``).
        archive: the archive's path on the server, below the base URL.
        config: the shipped config to run it with (``configs/<config>.yaml``).
    """

    dataset: str
    folder: str
    short: str
    archive: str
    config: str

    def url(self, base_url: str | None = None) -> str:
        """Where the archive is: ``base_url`` (default: the dataset's server) + ``archive``."""
        base = base_url if base_url is not None else (TUM_URL if self.dataset == "tum" else BONN_URL)
        return f"{base.rstrip('/')}/{self.archive}"

    @property
    def archive_name(self) -> str:
        return self.archive.rsplit("/", 1)[-1]


def _tum(camera: str, name: str) -> Entry:
    folder = f"rgbd_dataset_{camera}_{name}"
    return Entry("tum", folder, f"fr{camera[-1]}/{name}", f"{camera}/{folder}.tgz", "tum")


def entries() -> list[Entry]:
    """Every sequence known, TUM first."""
    tum = [_tum("freiburg3", name) for name in TUM_DYNAMIC]
    tum += [_tum(camera, name) for camera, names in TUM_STATIC.items() for name in names]
    bonn = [Entry("bonn", f"rgbd_bonn_{name}", name, f"rgbd_bonn_{name}.zip", "bonn") for name in BONN]
    return tum + bonn


def find(dataset: str, name: str) -> Entry:
    """The sequence ``name`` of ``dataset`` (``tum`` or ``bonn``): its folder name
    (``rgbd_dataset_freiburg3_walking_xyz``), its short name (``fr3/walking_xyz``,
    ``freiburg3/walking_xyz``; ``balloon``) or, for TUM, a name without the camera that only one
    camera has (``walking_xyz``).

    Raises:
        InputError: an unknown dataset or sequence (the closest known names suggested).
    """
    if dataset not in ("tum", "bonn"):
        raise InputError(f"dataset {dataset!r}: must be 'tum' or 'bonn'")
    known = [e for e in entries() if e.dataset == dataset]
    wanted = name.strip().strip("/")
    for e in known:
        if wanted in (e.folder, e.short, e.short.replace("fr", "freiburg", 1), f"rgbd_bonn_{e.short}"):
            return e
    bare = [e for e in known if e.dataset == "tum" and e.short.split("/", 1)[1] == wanted]
    if len(bare) == 1:
        return bare[0]
    if len(bare) > 1:
        raise InputError(f"{dataset} sequence {name!r}: several cameras have it; say which: "
                         + ", ".join(e.short for e in bare))
    close = difflib.get_close_matches(wanted, [e.short for e in known], n=3, cutoff=0.5)
    hint = f"; did you mean {', '.join(close)}?" if close else f" (known: {', '.join(e.short for e in known)})"
    raise InputError(f"{dataset} sequence {name!r}: unknown{hint}")
