"""The shipped model meets the I/O contract, and its metadata is what models/MODEL_CARD.md states."""

import re
from pathlib import Path

import numpy as np
import pytest

from blur_imu_ros.model import ModelRunner, default_model_path

CARD = Path(__file__).resolve().parents[1] / "models" / "MODEL_CARD.md"


@pytest.fixture(scope="module")
def runner() -> ModelRunner:
    return ModelRunner(default_model_path(), num_threads=1)


def card_metadata() -> dict[str, str]:
    """`key`: value lines of the card's "Metadata" section."""
    text = CARD.read_text()
    section = text.split("## Metadata", 1)[1].split("\n## ", 1)[0]
    return dict(re.findall(r"^- `([a-z_]+)`: `([^`]*)`", section, flags=re.M))


def test_shipped_model_loads_under_the_contract_at_224x320(runner: ModelRunner) -> None:
    meta = runner.metadata
    assert (meta.input_height, meta.input_width) == (224, 320)
    flow, depth = runner.run(np.zeros((1, 3, 224, 320), np.float32))
    s = meta.output_stride
    assert flow.shape == (2, 224 // s, 320 // s) and depth.shape == (224 // s, 320 // s)
    assert np.isfinite(flow).all() and (depth > 0).all()


def test_model_card_states_the_shipped_metadata(runner: ModelRunner) -> None:
    stated = card_metadata()
    assert {"input_height", "input_width", "output_stride", "flow_sign", "training_steps", "commit"} <= set(stated)
    actual = runner.metadata.to_props()
    for key, value in stated.items():
        assert actual.get(key) == value, f"MODEL_CARD.md says {key} = {value}, the model says {actual.get(key)}"
