import sys
import threading
from pathlib import Path

import pytest

from plem_runtime.description.package_path import PackagePath
from plem_runtime.description.xacro_expand import XacroError, expand
from conftest import write_package

HEAD = '<?xml version="1.0"?>\n<robot name="r" xmlns:xacro="http://www.ros.org/wiki/xacro">\n'


def make(tmp_path: Path, body: str, extra: dict[str, str] | None = None) -> Path:
    write_package(tmp_path / "p", {"package.xml": "<package><name>p_description</name></package>",
                                   "urdf/r.urdf.xacro": HEAD + body + "\n</robot>\n",
                                   **(extra or {})})
    return tmp_path / "p" / "urdf" / "r.urdf.xacro"


def pp_for(tmp_path: Path) -> PackagePath:
    return PackagePath(environ={"PLEM_PACKAGE_PATH": str(tmp_path)})


def test_find_resolves_through_the_package_path(tmp_path):
    top = make(tmp_path, '<xacro:include filename="$(find p_description)/urdf/inc.xacro"/>'
                         '<xacro:m/>',
               {"urdf/inc.xacro": HEAD + '<xacro:macro name="m"><link name="from_inc"/>'
                                         '</xacro:macro></robot>'})
    out = expand(top, pp_for(tmp_path))
    assert 'name="from_inc"' in out.xml
    assert (tmp_path / "p" / "urdf" / "inc.xacro").resolve() in out.includes


def test_find_of_an_unknown_package_names_it(tmp_path):
    top = make(tmp_path, '<xacro:include filename="$(find vendor_description)/x.xacro"/>')
    with pytest.raises(XacroError) as info:
        expand(top, pp_for(tmp_path))
    assert "vendor_description" in info.value.title
    assert "PLEM_PACKAGE_PATH" in info.value.how


def test_a_missing_argument_is_named_and_the_wrapper_fix_is_given(tmp_path):
    top = make(tmp_path, '<link name="$(arg robot_model)"/>')
    with pytest.raises(XacroError) as info:
        expand(top, pp_for(tmp_path))
    err = info.value
    assert err.code == "PLEM202" and err.missing_arg == "robot_model"
    assert "robot_model" in err.title
    assert "independently executable" in err.what
    assert "wrapper" in err.how and "xacro:include" in err.how


def test_arg_in_root_attributes_is_explained(tmp_path):
    path = tmp_path / "p" / "urdf" / "r.urdf.xacro"
    write_package(tmp_path / "p", {
        "package.xml": "<package><name>p_description</name></package>",
        "urdf/r.urdf.xacro": '<robot name="$(arg name)" xmlns:xacro="http://www.ros.org/wiki/xacro">'
                             '<xacro:arg name="name" default="r"/><link name="a"/></robot>'})
    with pytest.raises(XacroError) as info:
        expand(path, pp_for(tmp_path))
    assert "root <robot> element" in info.value.why
    # with the argument given it works: the trap is only the default
    assert "<link" in expand(path, pp_for(tmp_path), {"name": "r"}).xml


def test_mappings_dirname_and_non_string_values(tmp_path):
    top = make(tmp_path, '<xacro:arg name="n" default="1"/>'
                         '<link name="l$(arg n)"/><link name="$(dirname)"/>')
    out = expand(top, pp_for(tmp_path), {"n": 7})
    assert 'name="l7"' in out.xml
    assert f'name="{top.parent}"' in out.xml


def test_invalid_xml_gives_the_line(tmp_path):
    top = make(tmp_path, '<link name="a">\n<oops></link>')
    with pytest.raises(XacroError) as info:
        expand(top, pp_for(tmp_path))
    assert info.value.code == "PLEM203" and info.value.line == 4


def test_stdout_is_left_alone_and_warnings_are_captured(tmp_path, capsys):
    top = make(tmp_path, '<xacro:include filename="nothing_*.xacro"/><link name="a"/>')
    stdout = sys.stdout
    out = expand(top, pp_for(tmp_path))
    assert sys.stdout is stdout
    assert any("matched no files" in w for w in out.warnings)
    assert capsys.readouterr().err == ""


def test_expansion_is_safe_from_several_threads(tmp_path):
    paths = []
    for i in range(4):
        sub = tmp_path / f"t{i}"
        paths.append(make(sub, f'<xacro:arg name="n" default="{i}"/><link name="l$(arg n)"/>'))
    results: dict[int, str] = {}

    def work(i: int) -> None:
        for _ in range(20):
            results[i] = expand(paths[i], PackagePath(environ={})).xml

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in range(4):
        assert f'name="l{i}"' in results[i]


def test_where_is_the_innermost_file_and_line_xacro_reached(tmp_path):
    """A failing $(find) inside a macro body in an included file: WHERE names that file and
    line, not the top file."""
    inc = HEAD + ('<xacro:macro name="arm">\n  <link name="base"/>\n'
                  '  <xacro:include filename="$(find gone_description)/parts.xacro"/>\n'
                  '</xacro:macro>\n</robot>\n')
    top = make(tmp_path, '<xacro:include filename="$(find p_description)/urdf/inc/arm.xacro"/>'
                         '<xacro:arm/>', {"urdf/inc/arm.xacro": inc})
    with pytest.raises(XacroError) as info:
        expand(top, pp_for(tmp_path), display_name="urdf/r.urdf.xacro")
    err = info.value
    assert err.file.endswith("urdf/inc/arm.xacro") and err.line == 5, (err.file, err.line)
    # an unknown macro, called in the macro body of an included file
    inc2 = HEAD + '<xacro:macro name="arm">\n  <xacro:no_such_macro/>\n</xacro:macro>\n</robot>\n'
    top2 = make(tmp_path / "b", '<xacro:include filename="$(find p_description)/urdf/a.xacro"/>'
                                 '<xacro:arm/>', {"urdf/a.xacro": inc2})
    with pytest.raises(XacroError) as info:
        expand(top2, pp_for(tmp_path / "b"), display_name="urdf/r.urdf.xacro")
    assert info.value.file.endswith("urdf/a.xacro") and info.value.line == 4


def test_an_argument_declared_after_its_first_use_says_so(tmp_path):
    """PLEM202 said "no default is declared" when the default was declared, in a file
    included after the first use: xacro reads declarations in document order."""
    top = make(tmp_path, '<link name="$(arg name)_world"/>\n'
                         '<xacro:include filename="$(find p_description)/urdf/inc/args.xacro"/>',
               {"urdf/inc/args.xacro": HEAD + '<xacro:arg name="name" default="vbot"/></robot>'})
    with pytest.raises(XacroError) as info:
        expand(top, pp_for(tmp_path), display_name="urdf/r.urdf.xacro")
    err = info.value
    assert err.code == "PLEM202" and (err.file, err.line) == ("urdf/r.urdf.xacro", 3)
    assert "before xacro reads its declaration <xacro:arg name=\"name\" default=\"vbot\"> " \
           "at urdf/inc/args.xacro:3" in err.why
    assert '<xacro:arg name="name" default="vbot"/> above the include' in err.how
