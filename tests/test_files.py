"""Whole saves (course_utils.files): a folder replaced halfway is put back, nothing is left."""

from __future__ import annotations

from course_utils.files import PREVIOUS_SUFFIX, recover_previous, written_whole


def test_a_folder_replacement_that_died_between_its_renames_is_put_back(tmp_path):
    """The old checkpoint was renamed aside and the process died before the new one moved in:
    the next save (or read_run) renames the old one back first, so it is never lost."""
    target = tmp_path / "checkpoint"
    with written_whole(target) as temporary:
        temporary.mkdir()
        (temporary / "state").write_text("good")
    target.rename(target.with_name(target.name + PREVIOUS_SUFFIX))  # The kill, between renames.
    recover_previous(target)
    assert (target / "state").read_text() == "good"
    assert sorted(path.name for path in tmp_path.iterdir()) == ["checkpoint"]


def test_a_folder_is_swapped_whole_and_the_old_one_removed(tmp_path):
    target = tmp_path / "checkpoint"
    for content in ("first", "second"):
        with written_whole(target) as temporary:
            temporary.mkdir()
            (temporary / "state").write_text(content)
    assert (target / "state").read_text() == "second"
    assert sorted(path.name for path in tmp_path.iterdir()) == ["checkpoint"]
