"""open_onnx: every unusable model file is one InputError line naming the config key and the file."""

import pytest
import tiny_onnx

from d2gslam_warp.errors import InputError
from d2gslam_warp.separation.mobile_sam import MobileSam
from d2gslam_warp.separation.onnx_model import open_onnx
from d2gslam_warp.separation.selfie import SelfieSegmenter
from d2gslam_warp.separation.yolo_world import YoloWorldDetector
from d2gslam_warp.separation.yolox import YoloxDetector

KEY = "separation.test_model"
SELFIE_INPUTS = {"input_1:0": (1, 256, 256, 3)}


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    folder = tmp_path_factory.mktemp("onnx_models")
    return {"selfie": tiny_onnx.write_selfie_red(folder / "selfie.onnx"),
            "decoder": tiny_onnx.write_sam_decoder(folder / "decoder.onnx")}


def raises_input_error(*needles: str, call) -> str:
    with pytest.raises(InputError) as info:
        call()
    message = str(info.value)
    assert "\n" not in message
    for needle in needles:
        assert needle in message, f"{needle!r} not in {message!r}"
    return message


@pytest.mark.parametrize("path", [None, "", "  "])
def test_not_set(path):
    message = raises_input_error(KEY, "is not set", call=lambda: open_onnx(path, KEY, SELFIE_INPUTS, ()))
    assert repr(path) in message


def test_missing_file(tmp_path):
    path = tmp_path / "absent.onnx"
    raises_input_error(KEY, str(path), "does not exist", call=lambda: open_onnx(path, KEY, SELFIE_INPUTS, ()))


def test_directory_is_not_a_model(tmp_path):
    raises_input_error(KEY, str(tmp_path), call=lambda: open_onnx(tmp_path, KEY, SELFIE_INPUTS, ()))


@pytest.mark.parametrize("content", [b"", b"this is not an onnx model\x00\x01\x02\xff" * 10])
def test_garbage_file(tmp_path, content):
    path = tmp_path / "garbage.onnx"
    path.write_bytes(content)
    raises_input_error(KEY, str(path), "not a loadable ONNX model",
                       call=lambda: open_onnx(path, KEY, SELFIE_INPUTS, ()))


def test_wrong_input_name(models):
    path = models["selfie"]
    raises_input_error(KEY, str(path), "'images'", "input_1:0",
                       call=lambda: open_onnx(path, KEY, {"images": (1, 3, 416, 416)}, ()))


@pytest.mark.parametrize("shape", [(1, 320, 320, 3), (1, 3, 256, 256), (1, 256, 256)])
def test_wrong_fixed_shape_or_rank(models, shape):
    path = models["selfie"]
    raises_input_error(KEY, str(path), "input_1:0", "[1, 256, 256, 3]",
                       call=lambda: open_onnx(path, KEY, {"input_1:0": shape}, ()))


def test_wrong_output_name(models):
    path = models["selfie"]
    raises_input_error(KEY, str(path), "'output'", "activation_10",
                       call=lambda: open_onnx(path, KEY, SELFIE_INPUTS, ("output",)))


def test_free_dimensions_accepted(models):
    path = models["decoder"]
    # the graph's N is symbolic: any expected N fits it; -1 and None are free on our side
    for n in (-1, None, 7):
        session = open_onnx(path, KEY, {"point_coords": (1, n, 2), "point_labels": (1, n)}, ("masks",))
        assert {i.name for i in session.get_inputs()} >= {"point_coords", "point_labels"}
    assert open_onnx(models["selfie"], KEY, {"input_1:0": (1, -1, None, 3)}, ("activation_10",)) is not None


def test_models_report_their_own_keys(models, tmp_path):
    selfie = str(models["selfie"])
    raises_input_error("separation.yolox_model", selfie, "'images'", call=lambda: YoloxDetector(selfie))
    raises_input_error("separation.yolo_world_model", selfie, "'images'", call=lambda: YoloWorldDetector(selfie))
    raises_input_error("separation.selfie_model", "is not set", call=lambda: SelfieSegmenter(None))
    raises_input_error("separation.sam_encoder", selfie, "'input_image'",
                       call=lambda: MobileSam(selfie, models["decoder"]))
    encoder = tiny_onnx.write_sam_encoder(tmp_path / "encoder.onnx")
    missing = str(tmp_path / "decoder.onnx")
    raises_input_error("separation.sam_decoder", missing, call=lambda: MobileSam(encoder, missing))
