"""EWH_TEST_DOMAINS confines the suite's ROS domain ids, so two suites on one machine never meet."""

import pytest
from conftest import domain_range


def test_a_given_range_is_used_inclusive_and_the_default_avoids_the_low_ids():
    assert domain_range("100-140") == range(100, 141)
    assert domain_range("7-7") == range(7, 8)
    assert domain_range(None) == domain_range("") == range(20, 230)


@pytest.mark.parametrize("text, message", [
    ("100", "must be LO-HI"), ("a-b", "must be LO-HI"), ("1-2-3", "must be LO-HI"),
    ("140-100", "0 <= LO <= HI <= 232"), ("200-240", "0 <= LO <= HI <= 232"),
])
def test_a_malformed_range_is_refused_naming_the_variable(text, message):
    with pytest.raises(ValueError, match=f"EWH_TEST_DOMAINS.*{message}") as err:
        domain_range(text)
    assert repr(text) in str(err.value)


def test_each_test_worker_takes_its_own_slice_of_the_range():
    from conftest import worker_slice

    domains = range(20, 230)
    assert worker_slice(domains, None, None) == domains
    slices = [worker_slice(domains, f"gw{k}", "2") for k in range(2)]
    assert slices == [range(20, 125), range(125, 230)]
    assert not set(slices[0]) & set(slices[1])
    with pytest.raises(ValueError, match="3 ids cannot be shared by 4 test workers"):
        worker_slice(range(3), "gw0", "4")
