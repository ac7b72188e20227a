"""docs/scenes.md documents exactly the keys the scene loader accepts (SCENE_KEYS)."""

import re

import pytest
import yaml
from conftest import ROOT

from safelearn.errors import InputError
from safelearn.safety.scene import SCENE_KEYS, load_scene


def documented() -> dict[str, set[str]]:
    """Section -> the keys its table lists (`shape:<kind>` rows list their size keys)."""
    out: dict[str, set[str]] = {}
    section = None
    for line in (ROOT / "docs" / "scenes.md").read_text().splitlines():
        head = re.match(r"## `([a-z_]+)`", line)
        if head:
            section = head.group(1)
            out.setdefault(section, set())
            continue
        row = re.match(r"\| `([a-z_:]+)` \| (.*?) \|", line)
        if row and section:
            if row.group(1).startswith("shape:"):
                out[row.group(1)] = set(re.findall(r"`([a-z_]+)`", row.group(2)))
            else:
                out[section].add(row.group(1))
    return out


def test_the_scene_reference_holds_the_loaders_keys():
    assert documented() == {k: set(v) for k, v in SCENE_KEYS.items()}


def test_a_key_the_reference_does_not_list_is_refused(tmp_path):
    spec = yaml.safe_load((ROOT / "scenes" / "station_rack.yaml").read_text())
    spec["rack"]["colour"] = "grey"
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(spec))
    with pytest.raises(InputError, match=r"rack.colour: unknown key"):
        load_scene(path)
