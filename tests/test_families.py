"""The registry of categories and prior families is complete and is what the rest reads."""

import pytest

from efem_np import families, scenes, shapes
from efem_np.config import NetworkConfig
from efem_np.families import CATEGORIES, DEFAULT_FAMILY, FAMILIES, family_covering
from efem_np.solver.config import preset_names


def test_every_family_category_has_a_generator_and_every_preset_a_family():
    for family in FAMILIES.values():
        assert family.categories and all(c in CATEGORIES for c in family.categories), family.name
    owned = [p for f in FAMILIES.values() for p in f.presets]
    assert len(owned) == len(set(owned))
    assert sorted(owned) == preset_names()
    assert DEFAULT_FAMILY in FAMILIES


def test_the_networks_and_augmentations_are_valid_configs():
    from efem_np.train.augment import AugmentConfig

    for family in FAMILIES.values():
        net = NetworkConfig(**family.network)
        aug = AugmentConfig.for_category(family.name)
        assert aug.n_points == net.n_points, family.name
        s = family.schedule
        assert all(0 < m <= s.iterations for m in s.lr_milestones) and s.val_every >= 1 and s.checkpoint_every >= 1
        assert family.n_store >= 1


def test_shapes_and_scenes_list_the_registry():
    assert shapes.CATEGORIES == tuple(CATEGORIES)
    assert shapes.KITCHEN == scenes.KITCHEN == FAMILIES["kitchen"].categories
    assert scenes.CATEGORIES == tuple(CATEGORIES) + ("kitchen",)
    for name, category in CATEGORIES.items():
        module, _, function = category.generator.partition(":")
        assert callable(getattr(__import__(f"efem_np.shapes.{module}", fromlist=[function]), function)), name


def test_family_covering_needs_exactly_its_categories():
    assert family_covering(["mug", "can", "bowl", "bottle"]).name == "kitchen"
    assert family_covering(("chair",)).name == "chair"
    assert family_covering(["bowl"]) is None and family_covering(None) is None


def test_entries_are_read_only():
    with pytest.raises(TypeError):
        FAMILIES["chair"].network["n_points"] = 512
    with pytest.raises(AttributeError):
        families.FAMILIES["mug"].n_store = 1
