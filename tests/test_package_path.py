from pathlib import Path

import pytest

from plem_runtime.errors import PackageNotFoundError
from plem_runtime.description.package_path import PackagePath, builtin_root
from conftest import write_package

XML = "<package format='3'><name>{}</name></package>"


def pkg(root: Path, folder: str, name: str) -> Path:
    write_package(root / folder, {"package.xml": XML.format(name)})
    return (root / folder).resolve()


def test_builtins_are_found_without_any_environment():
    pp = PackagePath(environ={})
    for name in ("wim_description", "indy7_v2_description", "indy12_v2_description",
                 "indyrp2_description", "indyrp2_v2_description"):
        found = pp.find(name)
        assert found.source == "built-in"
        assert found.path.parent == builtin_root().resolve()


def test_lookup_order_first_match_wins(tmp_path):
    plem = pkg(tmp_path / "plem", "a", "wim_description")
    ament = pkg(tmp_path / "ament" / "share", "wim_description", "wim_description")
    ros = pkg(tmp_path / "ros", "b", "wim_description")
    env = {"PLEM_PACKAGE_PATH": str(tmp_path / "plem"),
           "AMENT_PREFIX_PATH": str(tmp_path / "ament"),
           "ROS_PACKAGE_PATH": str(tmp_path / "ros")}
    assert PackagePath(environ=env).find("wim_description").path == plem
    env.pop("PLEM_PACKAGE_PATH")
    assert PackagePath(environ=env).find("wim_description").path == ament
    env.pop("AMENT_PREFIX_PATH")
    assert PackagePath(environ=env).find("wim_description").path == ros
    env.pop("ROS_PACKAGE_PATH")
    assert PackagePath(environ=env).find("wim_description").source == "built-in"


def test_package_name_comes_from_package_xml_not_the_folder(tmp_path):
    where = pkg(tmp_path, "some_folder", "my_robot_description")
    pp = PackagePath(environ={"PLEM_PACKAGE_PATH": str(tmp_path)})
    assert pp.find("my_robot_description").path == where
    with pytest.raises(PackageNotFoundError):
        pp.find("some_folder")


@pytest.mark.parametrize("depth", [0, 1, 2])
def test_plem_package_path_folder_is_a_package_or_holds_them_two_levels_down(tmp_path, depth):
    folder = tmp_path / "ws"
    rel = "/".join(["src", "group"][:depth]) or "."
    where = pkg(folder, rel, "deep_description")
    pp = PackagePath(environ={"PLEM_PACKAGE_PATH": str(folder)})
    assert pp.find("deep_description").path == where


def test_three_levels_down_is_not_scanned(tmp_path):
    pkg(tmp_path / "ws", "a/b/c", "too_deep_description")
    pp = PackagePath(environ={"PLEM_PACKAGE_PATH": str(tmp_path / "ws")})
    with pytest.raises(PackageNotFoundError):
        pp.find("too_deep_description")


def test_colon_separated_path_is_searched_in_order(tmp_path):
    first = pkg(tmp_path / "one", ".", "dup_description")
    pkg(tmp_path / "two", ".", "dup_description")
    env = {"PLEM_PACKAGE_PATH": f"{tmp_path / 'one'}:{tmp_path / 'two'}"}
    assert PackagePath(environ=env).find("dup_description").path == first


def test_unknown_package_lists_searched_folders_and_suggests_close_names(tmp_path):
    pp = PackagePath(environ={"PLEM_PACKAGE_PATH": str(tmp_path)})
    with pytest.raises(PackageNotFoundError) as info:
        pp.find("indy7_v2_descripton")
    err = info.value
    assert err.code == "PLEM001"
    assert str(tmp_path) in err.why and "built-in" in err.why
    assert "indy7_v2_description" in err.how
    text = err.render()
    assert text.startswith("ERROR: Package 'indy7_v2_descripton' not found")
    for label in ("WHAT:", "WHY:", "HOW:"):
        assert label in text


def test_resolve_accepts_a_path_and_makes_it_findable_by_name(tmp_path):
    where = pkg(tmp_path, "x", "pathbot_description")
    pp = PackagePath(environ={})
    assert pp.resolve(str(where)).name == "pathbot_description"
    assert pp.find("pathbot_description").path == where


def test_resolve_path_without_package_xml_is_an_error(tmp_path):
    with pytest.raises(PackageNotFoundError) as info:
        PackagePath(environ={}).resolve(str(tmp_path))
    assert info.value.code == "PLEM002"


def test_symlink_loops_and_unreadable_entries_do_not_break_the_scan(tmp_path):
    (tmp_path / "loop").symlink_to(tmp_path / "loop")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    write_package(tmp_path / "bad", {"package.xml": "\x00\x01 not xml"})
    where = pkg(tmp_path, "good", "good_description")
    pp = PackagePath(environ={"PLEM_PACKAGE_PATH": str(tmp_path)})
    assert pp.find("good_description").path == where
