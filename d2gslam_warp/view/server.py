"""The viser scene and controls of a run directory (``d2gslam view OUT``, ``apps/viewer.py``).

Scene nodes (viser names):

* ``/map/static``: the static Gaussians as splats (or, with ``points``, their centres as coloured
  points, for browsers that cannot draw splats);
* ``/map/dynamic``: the dynamic Gaussians sliced at the chosen frame's time, the same way;
* ``/trajectory/estimated`` (orange) and ``/trajectory/ground_truth`` (green, when the input
  folder has one, aligned into the run's frame): camera paths as line segments;
* ``/frames/<i>``: a small frustum per frame; ``/frames/current``: the chosen frame's frustum
  holding its input image (when the input folder is given; tinted red on moving pixels while
  the mask overlay is on).

Browsers start over the first camera's shoulder (``content.first_frame_viewpoint``), the scene's
up direction that camera's image-up. Controls: a frame slider (the dynamic map is sliced at that
frame's time), play / pause, one step back or forward, and visibility toggles for the static map,
the dynamic map, the trajectories and the frustums, and the mask overlay.
"""

import math
import os
import socket
import threading

import numpy as np
import viser

from d2gslam_warp.view.content import (RunView, Splats, Viewpoint, dynamic_splats, first_frame_viewpoint, path_segments,
                                       pose_wxyz_position, static_splats, tinted, visible)

ESTIMATED_COLOUR = (255, 140, 0)
"""Estimated trajectory and frustums (RGB)."""
GROUND_TRUTH_COLOUR = (40, 170, 60)
"""Ground-truth trajectory (RGB)."""
CURRENT_COLOUR = (30, 110, 255)
"""The chosen frame's frustum (RGB)."""


def set_initial_camera(server: viser.ViserServer, view: Viewpoint) -> None:
    """Start new browsers (and "reset view") at ``view``, with the scene's up direction its up."""
    server.scene.set_up_direction(tuple(float(v) for v in view.up))
    camera = server.initial_camera
    camera.position, camera.look_at, camera.up = view.position, view.look_at, view.up


class RunViewer:
    """Builds a :class:`RunView` into a viser server's scene and GUI, and keeps them in step.

    Args:
        server: the viser server to draw into.
        view: the run's maps and frames.
        points: draw Gaussians as points instead of splats.
        min_opacity: sliced dynamic Gaussians fainter than this are not drawn.
        fps: frames per second while playing.
        frustum_scale: frustum size, metres.
    """

    def __init__(self, server: viser.ViserServer, view: RunView, points: bool = False, min_opacity: float = 0.02,
                 fps: float = 10.0, frustum_scale: float = 0.05):
        self.server = server
        self.view = view
        self.points = points
        self.min_opacity = min_opacity
        self.period = 1.0 / fps
        self.frustum_scale = frustum_scale
        self.lock = threading.Lock()
        self.playing = False
        self.stopped = threading.Event()
        self.frame = 0
        splats = static_splats(view.maps.static)
        set_initial_camera(server, first_frame_viewpoint(view.maps.poses_wc[0], splats.centers))
        self.static_node = self.draw("/map/static", splats)
        self.dynamic_node = None
        self.current_node = None
        self.trajectory_nodes = self.draw_trajectories()
        self.frustum_nodes = self.draw_frustums()
        self.build_gui()
        self.set_frame(0)
        self.player = threading.Thread(target=self.play_loop, daemon=True)
        self.player.start()

    def draw(self, name: str, splats: Splats):
        """Add ``splats`` under ``name`` (replacing a node of that name)."""
        if self.points:
            return self.server.scene.add_point_cloud(name, splats.centers, (splats.rgbs * 255).astype(np.uint8),
                                                     point_size=0.01)
        return self.server.scene.add_gaussian_splats(name, splats.centers, splats.covariances, splats.rgbs,
                                                     splats.opacities)

    def draw_trajectories(self) -> list:
        nodes = []
        if self.view.frames > 1:
            nodes.append(self.server.scene.add_line_segments("/trajectory/estimated",
                                                             path_segments(self.view.maps.poses_wc), ESTIMATED_COLOUR,
                                                             thickness=2.0, thickness_units="screen"))
        if self.view.gt_wc is not None and len(self.view.gt_wc) > 1:
            nodes.append(self.server.scene.add_line_segments("/trajectory/ground_truth", path_segments(self.view.gt_wc),
                                                             GROUND_TRUTH_COLOUR, thickness=2.0,
                                                             thickness_units="screen"))
        return nodes

    def frustum_shape(self) -> tuple[float, float]:
        """Vertical field of view (radians) and aspect ratio of the run's camera."""
        k = self.view.maps.intrinsics
        return 2.0 * math.atan(0.5 * k.height / k.fy), k.width / k.height

    def draw_frustums(self) -> list:
        fov, aspect = self.frustum_shape()
        nodes = []
        for i, T_wc in enumerate(self.view.maps.poses_wc):
            wxyz, position = pose_wxyz_position(T_wc)
            nodes.append(self.server.scene.add_camera_frustum(f"/frames/{i}", fov, aspect, scale=0.5 * self.frustum_scale,
                                                              color=ESTIMATED_COLOUR, wxyz=wxyz, position=position,
                                                              thickness=1.0, thickness_units="screen"))
        return nodes

    def build_gui(self) -> None:
        gui = self.server.gui
        n = self.view.frames
        with gui.add_folder("Time"):
            self.slider = gui.add_slider("frame", 0, max(n - 1, 1), 1, 0, disabled=n < 2)
            self.clock = gui.add_markdown("")
            self.play_button = gui.add_button("play / pause")
            self.back_button = gui.add_button("step back")
            self.next_button = gui.add_button("step forward")
        with gui.add_folder("Show"):
            self.static_box = gui.add_checkbox("static map", True)
            self.dynamic_box = gui.add_checkbox("dynamic map", True)
            self.trajectory_box = gui.add_checkbox("trajectories", True)
            self.frustum_box = gui.add_checkbox("frustums", True)
            self.mask_box = gui.add_checkbox("motion-mask overlay", False)
        self.slider.on_update(lambda _: self.set_frame(int(self.slider.value)))
        self.play_button.on_click(lambda _: self.toggle_play())
        self.back_button.on_click(lambda _: self.step(-1))
        self.next_button.on_click(lambda _: self.step(1))
        self.static_box.on_update(lambda _: setattr(self.static_node, "visible", self.static_box.value))
        self.dynamic_box.on_update(lambda _: self.refresh())
        self.trajectory_box.on_update(lambda _: self.set_visible(self.trajectory_nodes, self.trajectory_box.value))
        self.frustum_box.on_update(lambda _: self.set_visible(self.frustum_nodes + [self.current_node],
                                                                self.frustum_box.value))
        self.mask_box.on_update(lambda _: self.refresh())

    @staticmethod
    def set_visible(nodes: list, shown: bool) -> None:
        for node in nodes:
            if node is not None:
                node.visible = shown

    def set_frame(self, index: int) -> None:
        """Show frame ``index``: its time's dynamic map and its frustum with its image."""
        with self.lock:
            self.frame = min(max(index, 0), self.view.frames - 1)
            self.refresh_locked()

    def refresh(self) -> None:
        with self.lock:
            self.refresh_locked()

    def refresh_locked(self) -> None:
        i, view = self.frame, self.view
        self.clock.content = f"frame {i} of {view.frames}, t = {view.time(i):.3f} s"
        if self.dynamic_node is not None:
            self.dynamic_node.remove()
            self.dynamic_node = None
        if view.maps.dynamic is not None and self.dynamic_box.value:
            splats = visible(dynamic_splats(view.maps.dynamic, view.time(i)), self.min_opacity)
            if len(splats):
                self.dynamic_node = self.draw("/map/dynamic", splats)
        fov, aspect = self.frustum_shape()
        wxyz, position = pose_wxyz_position(view.maps.poses_wc[i])
        image = view.images[i]
        if image is not None and self.mask_box.value and view.masks[i] is not None:
            image = tinted(image, view.masks[i])
        self.current_node = self.server.scene.add_camera_frustum(
            "/frames/current", fov, aspect, scale=self.frustum_scale, color=CURRENT_COLOUR, image=image, wxyz=wxyz,
            position=position, thickness=2.0, thickness_units="screen", visible=self.frustum_box.value)

    def step(self, delta: int) -> None:
        """Move the slider ``delta`` frames, wrapping around."""
        self.slider.value = (int(self.slider.value) + delta) % self.view.frames

    def toggle_play(self) -> None:
        self.playing = not self.playing

    def play_loop(self) -> None:
        while not self.stopped.wait(self.period):
            if self.playing and self.view.frames > 1:
                self.step(1)

    def close(self) -> None:
        """Stop the player thread."""
        self.stopped.set()
        self.player.join()


def check_port(port: int, flag: str) -> None:
    """Raise InputError naming ``flag`` unless ``port`` is 0 (any free port) to 65535."""
    from d2gslam_warp.errors import InputError

    if not 0 <= port <= 65535:
        raise InputError(f"{flag}: must be 0 to 65535, got {port}")


def free_port(host: str, port: int, flag: str) -> int:
    """Bind a socket to ``host:port`` the way the server will, and release it: the port itself,
    or for 0 a free one. Checked here because the server binds in a thread of its own, where a
    failure (an unknown host, a port in use at the top of the range) ends that thread and leaves
    the caller waiting; and because it would silently move to the next port when this one is used.

    Raises:
        InputError: the host cannot be resolved, or the address cannot be bound.
    """
    from d2gslam_warp.errors import InputError

    host_flag = flag.replace("port", "host")
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    except (socket.gaierror, UnicodeError) as exc:
        raise InputError(f"{host_flag} {host!r}: cannot resolve the host ({getattr(exc, 'strerror', None) or exc})"
                         ) from None
    with socket.socket(family, kind, proto) as probe:
        if os.name == "posix":
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server does
        try:
            probe.bind(address)
        except OSError as exc:
            raise InputError(f"{host}:{port} ({flag}): cannot listen ({exc.strerror or exc})") from None
        return probe.getsockname()[1]


def listen(host: str, port: int, flag: str = "--port") -> viser.ViserServer:
    """A viser server on ``host:port`` (0: any free port); ``flag`` names the port option in errors.

    Raises:
        InputError: a port outside 0-65535, an unknown host, or an address that cannot be listened on.
    """
    from d2gslam_warp.errors import InputError

    check_port(port, flag)
    port = free_port(host, port, flag)
    try:
        return viser.ViserServer(host=host, port=port, verbose=False)
    except OSError as exc:
        raise InputError(f"{host}:{port} ({flag}): cannot listen ({exc.strerror or exc})") from exc


def open_viewer(run_dir: str, data_dir: str | None, host: str, port: int, device: str, points: bool,
                fps: float) -> tuple[viser.ViserServer, RunViewer]:
    """Load a run directory and serve it; returns the server and the viewer (both running)."""
    from d2gslam_warp.device import check_device
    from d2gslam_warp.errors import InputError
    from d2gslam_warp.replay import load_run
    from d2gslam_warp.view.content import read_run_view

    check_device(device, "--device")
    check_port(port, "--port")
    if not fps > 0:
        raise InputError(f"--fps: must be positive, got {fps}")
    view = read_run_view(load_run(run_dir, device), run_dir, data_dir)
    server = listen(host, port)
    return server, RunViewer(server, view, points=points, fps=fps)
