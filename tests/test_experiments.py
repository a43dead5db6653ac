"""The experiment registry (workbench.experiments): the run order names the scripts that exist."""

from workbench.experiments import ORDER, available


def test_every_name_in_the_run_order_is_a_script():
    # a name left in ORDER after its script was renamed would only drop out of the order silently
    names = [e.name for e in available()]
    assert set(ORDER) <= set(names)
    assert names[:len(ORDER)] == ORDER  # the ordered ones first, in that order


def test_the_online_reports_are_two_experiments_with_their_titles():
    titles = {e.name: e.title for e in available()}
    assert titles["online-estimation"].startswith("Online estimation:")
    assert titles["online-noise"].startswith("Online estimation under noise:")
    # listed next to each other (the index reads them together); the spring change and EMPS run they
    # share (studies.shared) are computed by whichever runs first
    assert ORDER.index("online-noise") == ORDER.index("online-estimation") + 1
