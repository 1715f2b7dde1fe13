"""The detector's hold (``separation.hold_frames``) across frames."""

from d2gslam_warp.separation.motion_mask import MotionMask


class Hold:
    """Hands each frame the previous frame's mask while the detector's last verdict of
    moving content is recent (``motion_mask``'s ``held`` argument)."""

    def __init__(self, frames: int):
        self.frames = frames
        self.since_detection: int | None = None
        self.previous: MotionMask | None = None

    def held(self) -> MotionMask | None:
        """The previous mask, or None when there is none or the hold has run out."""
        recent = self.since_detection is not None and self.since_detection < self.frames
        return self.previous if recent and self.previous.masked else None

    def remember(self, mask: MotionMask) -> None:
        """Take the frame's mask."""
        if mask.detected:
            self.since_detection = 0
        elif self.since_detection is not None:
            self.since_detection += 1
        self.previous = mask

    def state_dict(self) -> dict:
        return {"since_detection": self.since_detection,
                "previous": None if self.previous is None else self.previous.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.since_detection = state["since_detection"]
        self.previous = None if state["previous"] is None else MotionMask(**state["previous"])
