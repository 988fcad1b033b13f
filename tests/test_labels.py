"""The one label table."""

import numpy as np
import pytest

from landsite import labels
from landsite.errors import InputError


def test_table_is_dense_and_consistent():
    assert [lab.id for lab in labels.LABELS] == list(range(labels.NUM_CLASSES))
    assert len({lab.name for lab in labels.LABELS}) == labels.NUM_CLASSES
    assert len({lab.colour for lab in labels.LABELS}) == labels.NUM_CLASSES
    assert ((labels.WEIGHTS >= 0) & (labels.WEIGHTS <= 1)).all()


def test_paper_weights_and_truth_flags():
    assert labels.BY_NAME["sidewalk"].weight == 0.8
    assert labels.BY_NAME["building"].weight == 0.0
    landable = {lab.name for lab in labels.LABELS if lab.landable}
    assert landable == {"sidewalk", "plaza", "grass"}
    transient = {lab.name for lab in labels.LABELS if lab.transient}
    assert transient == {"vehicle", "street_furniture", "person"}
    assert not (labels.LANDABLE & labels.TRANSIENT).any()


def test_check_label_array_names_the_bad_value():
    assert labels.check_label_array(np.array([[0, 3], [11, 2]])).dtype == np.uint8
    with pytest.raises(InputError, match=r"unknown label id 42 at index \(1, 0\)"):
        labels.check_label_array(np.array([[0, 3], [42, 2]]))
    with pytest.raises(InputError, match="integer"):
        labels.check_label_array(np.array([0.5]))
    with pytest.raises(InputError, match="unknown label name 'roof'"):
        labels.label_id("roof")
    assert labels.colourise(np.array([3])).tolist() == [[244, 35, 232]]
