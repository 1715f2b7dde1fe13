"""A bare viser websocket client for tests: connects like the browser and decodes what the server sends."""

import time

import msgspec
import viser
import websockets.sync.client
import zstandard


def decode(frame: bytes) -> list[dict]:
    """The messages of one server frame: [8 B msgpack size][8 B zstd size][zstd msgpack][binary buffers]."""
    size = int.from_bytes(frame[0:8], "little")
    packed = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + packed], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])


class SceneClient:
    """A connection to a viser server on 127.0.0.1 that collects every message it receives."""

    def __init__(self, port: int):
        self.ws = websockets.sync.client.connect(f"ws://127.0.0.1:{port}",
                                                 subprotocols=[f"viser-v{viser.__version__}"])
        self.messages: list[dict] = []

    def read(self, seconds: float) -> list[dict]:
        """Collect messages for up to ``seconds`` (stopping after 1 s of silence); returns the new ones."""
        start, new = time.monotonic(), []
        while time.monotonic() - start < seconds:
            try:
                frame = self.ws.recv(timeout=1.0)
            except TimeoutError:
                break
            new += decode(frame)
        self.messages += new
        return new

    def names(self, message_type: str, messages: list[dict] | None = None) -> set[str]:
        """Names of the scene nodes added by messages of ``message_type`` (e.g. GaussianSplatsMessage)."""
        return {m["name"] for m in (self.messages if messages is None else messages) if m.get("type") == message_type}

    def close(self) -> None:
        self.ws.close()
