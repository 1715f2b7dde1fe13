"""The detector's hold (``separation.hold_frames``) across frames."""

from d2gslam_warp.separation.motion_mask import MotionMask


class Hold:
    """Hands each frame the previous frame's mask of record while the detector's last verdict of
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
        """Take the frame's mask of record."""
        if mask.detected:
            self.since_detection = 0
        elif self.since_detection is not None:
            self.since_detection += 1
        self.previous = mask
