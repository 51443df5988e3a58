import os
import sys
import threading
from pathlib import Path

import pytest

from plem_runtime.description.package_path import PackagePath
from plem_runtime.description.xacro_expand import Limits, XacroError, expand
from conftest import run_plem, write_package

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


# --- the bounds of one expansion (issue 28, item 6) ----------------------------------------
def include_in(pkg: Path, rel: str) -> Path:
    """Add <xacro:include filename=rel/> (relative to urdf/) to the package's top xacro."""
    top = next((pkg / "urdf").glob("*.urdf.xacro"))
    top.write_text(top.read_text().replace(
        "</robot>", f'<xacro:include filename="{rel}"/>\n</robot>'))
    return top


def yaml_in(pkg: Path, rel: str, use: str = "${len(d)}") -> Path:
    """Make the package's top xacro read ``rel`` (relative to urdf/) with xacro.load_yaml."""
    top = next((pkg / "urdf").glob("*.urdf.xacro"))
    top.write_text(top.read_text().replace(
        "</robot>", f'<xacro:property name="d" value="${{xacro.load_yaml(\'{rel}\')}}"/>\n'
                    f'<link name="yaml_{use}"/>\n</robot>'))
    return top


def plain_output(proc) -> str:
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0, out
    assert "Traceback" not in out and "WHAT:" in out and "HOW:" in out, out
    return out


@pytest.mark.parametrize("kind,make_file,read_as", [
    ("FIFO", os.mkfifo, "include"),
    ("character device", lambda p: p.symlink_to("/dev/zero"), "include"),
    ("directory", Path.mkdir, "include"),
    ("FIFO", os.mkfifo, "load_yaml"),
    ("character device", lambda p: p.symlink_to("/dev/zero"), "load_yaml"),
])
def test_a_file_that_is_not_a_regular_file_is_named_and_never_read(make_pkg, kind, make_file,
                                                                   read_as):
    """An included FIFO hung the validator (and the launch) in open(); /dev/zero read as
    "not valid XML", a folder as "xacro failed". Each is refused before it is opened."""
    pkg = make_pkg()
    name = "extra.xacro" if read_as == "include" else "extra.yaml"
    make_file(pkg / "urdf" / name)
    (include_in if read_as == "include" else yaml_in)(pkg, name)
    out = plain_output(run_plem("validate-description", str(pkg), timeout=60))
    assert f"urdf/{name} is not a regular file" in out and kind in out, out
    assert "PLEM004" in out


def test_every_file_read_in_an_expansion_has_a_size_cap(tmp_path):
    """Only the top file had a cap: a 50 MB include never finished expanding (2.6 GB after
    120 s), and a YAML file of any size was read whole. Each include is held to 8 MiB and
    each YAML file to 1 MiB (a comment is enough to make a large file here)."""
    big = "<!--" + "x" * (9 * 1024 * 1024) + "-->"
    top = make(tmp_path, '<xacro:include filename="big.xacro"/>',
               {"urdf/big.xacro": HEAD + big + "\n</robot>\n"})
    with pytest.raises(XacroError) as info:
        expand(top, pp_for(tmp_path), display_name="urdf/r.urdf.xacro")
    err = info.value
    assert err.title == "urdf/big.xacro is too large to be part of a robot description"
    assert "8 MiB" in err.what and err.file == "urdf/big.xacro" and err.how
    top = make(tmp_path / "y", '<xacro:property name="d" value="${xacro.load_yaml(\'c.yaml\')}"/>'
                               '<link name="n${d.a}"/>',
               {"urdf/c.yaml": "#" + "x" * (1024 * 1024 + 1) + "\na: 1\n"})
    with pytest.raises(XacroError) as info:
        expand(top, pp_for(tmp_path / "y"), display_name="urdf/r.urdf.xacro")
    assert info.value.file == "urdf/c.yaml" and "1 MiB" in info.value.what


def test_the_files_of_one_expansion_share_a_byte_budget(tmp_path):
    """Each under its cap, but read again and again (an include in a macro called in a
    loop): 16 MiB for the whole expansion."""
    part = HEAD + "<!--" + "x" * (5 * 1024 * 1024) + "-->\n</robot>\n"
    top = make(tmp_path, '<xacro:include filename="part.xacro"/>' * 4, {"urdf/part.xacro": part})
    with pytest.raises(XacroError) as info:
        expand(top, pp_for(tmp_path), display_name="urdf/r.urdf.xacro")
    err = info.value
    assert err.title == "xacro read too much to expand (urdf/part.xacro)", err.title
    assert "16 MiB" in err.why and err.code == "PLEM201"


BOMB = "\n".join(['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]'] + [
    f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 10)])


def test_a_yaml_alias_bomb_is_refused_before_it_expands(tmp_path):
    """9^10 strings from 1 kB, through xacro.load_yaml: 2.5 GB, then MemoryError, once the
    description printed it. Aliases are counted as they expand (each distinct node once),
    and an alias inside the node it names (a structure without end) is refused too."""
    top = make(tmp_path, '<xacro:property name="d" value="${xacro.load_yaml(\'bomb.yaml\')}"/>'
                         '<link name="n${len(d)}"/>', {"urdf/bomb.yaml": BOMB})
    with pytest.raises(XacroError) as info:
        expand(top, pp_for(tmp_path), display_name="urdf/r.urdf.xacro")
    err = info.value
    assert err.title == "A YAML file expands past the node limit (urdf/bomb.yaml)"
    assert "100000 nodes" in err.why and err.file == "urdf/bomb.yaml"
    top = make(tmp_path / "s", '<xacro:property name="d" value="${xacro.load_yaml(\'s.yaml\')}"/>'
                               '<link name="n${len(d)}"/>', {"urdf/s.yaml": "a: &a [1, *a]\n"})
    with pytest.raises(XacroError, match="refers to itself"):
        expand(top, pp_for(tmp_path / "s"))
    # aliases as configurations use them still load, as they do with xacro
    top = make(tmp_path / "ok", '<xacro:property name="d" value="${xacro.load_yaml(\'k.yaml\')}"/>'
                                '<link name="n${d.right.x}_${d[\'left\'][\'y\']}"/>',
               {"urdf/k.yaml": "left: &base {x: 1, y: !degrees 180}\nright: *base\n"})
    assert '<link name="n1_3.14159' in expand(top, pp_for(tmp_path / "ok")).xml


def test_an_expansion_has_an_element_and_a_text_budget(tmp_path):
    """A flat macro of 10^5 elements ran for over 300 s; memory grows with the elements and
    the text an expansion makes. 50,000 elements and 32 Mi characters per expansion."""
    many = "<g>" + "<a/>" * 60_000 + "</g>"
    top = make(tmp_path, f'<xacro:macro name="m"><link name="x">{many}</link></xacro:macro>'
                         '<xacro:m/>')
    with pytest.raises(XacroError) as info:
        expand(top, pp_for(tmp_path), display_name="urdf/r.urdf.xacro")
    err = info.value
    assert err.title == "The expanded description has too many elements (urdf/r.urdf.xacro)"
    assert "50000 XML elements" in err.why and "Limits of a description" in err.what
    top = make(tmp_path / "t", '<xacro:property name="s" value="${\'x\' * 1048576}"/>'
                               '<xacro:macro name="m"><link name="${s}"/></xacro:macro>'
               + "<xacro:m/>" * 40)
    with pytest.raises(XacroError) as info:
        expand(top, pp_for(tmp_path / "t"))
    assert "too much text" in info.value.title and str(32 * 1024 * 1024) in info.value.why
    # a list becomes text too, in an attribute: its length counts
    top = make(tmp_path / "l", '<xacro:macro name="m"><link name="${python.list(python.range('
                               '100000))}"/></xacro:macro>' + "<xacro:m/>" * 20)
    with pytest.raises(XacroError, match="too much text"):
        expand(top, pp_for(tmp_path / "l"), limits=Limits(text_chars=1_000_000))


def test_an_expansion_has_a_time_budget(tmp_path):
    """Each hook checks the clock: a macro tree of 2^40 calls, with the element budget out
    of the way, ends at the time limit."""
    body = '<xacro:macro name="m0"><link name="l"/></xacro:macro>' + "".join(
        f'<xacro:macro name="m{i}"><xacro:m{i - 1}/><xacro:m{i - 1}/></xacro:macro>'
        for i in range(1, 41)) + "<xacro:m40/>"
    top = make(tmp_path, body)
    with pytest.raises(XacroError) as info:
        expand(top, pp_for(tmp_path), display_name="urdf/r.urdf.xacro",
               limits=Limits(seconds=1.0, elements=10 ** 12))
    assert info.value.title == "xacro took too long to expand (urdf/r.urdf.xacro)"
    assert "time limit of 1 s" in info.value.why


def test_the_bounded_expansion_gives_xacros_own_output(tmp_path):
    """The hooks redo xacro's tree edits (replace_node, remove_previous_comments) in linear
    time: the output is xacro's own, comments, blocks, conditions and includes included."""
    import xacro

    body = ('<!-- before m -->\n<xacro:macro name="m" params="n *blk **many">\n'
            '  <!-- in m -->\n  <link name="l${n}"><xacro:insert_block name="blk"/></link>\n'
            '  <xacro:insert_block name="many"/>\n</xacro:macro>\n'
            '<!-- a comment --><xacro:property name="p" value="2"/>\n'
            '<xacro:m n="1"><visual/><many><a/><!-- c --><b/></many></xacro:m>\n'
            '<xacro:if value="${p == 2}"><!-- kept --><link name="if"/>text</xacro:if>\n'
            '<xacro:unless value="true"><link name="gone"/></xacro:unless>\n'
            '<!-- two -->\n\n<!-- comments --><xacro:include filename="inc.xacro"/>\n'
            '<xacro:m n="2"><collision/><many/></xacro:m><tail/>')
    top = make(tmp_path, body, {"urdf/inc.xacro": HEAD + '<!-- i --><link name="inc"/>'
                                                       '<xacro:m n="3"><x/><many/></xacro:m>'
                                                       '</robot>'})
    ours = expand(top, pp_for(tmp_path)).xml
    xacro.all_includes = []
    theirs = xacro.process_file(str(top)).toprettyxml(indent="  ")
    assert ours == theirs and 'name="l3"' in ours and "<!-- kept -->" in ours


# --- messages that name the cause (issue 28, item 16) ---------------------------------------
def test_an_include_cycle_names_the_chain_of_files(tmp_path):
    """It read "macro recursion too deep (a macro that calls itself?)"."""
    top = make(tmp_path, '<xacro:include filename="a.xacro"/>', {
        "urdf/a.xacro": HEAD + '<xacro:include filename="b.xacro"/></robot>',
        "urdf/b.xacro": HEAD + '<xacro:include filename="a.xacro"/></robot>'})
    with pytest.raises(XacroError) as info:
        expand(top, pp_for(tmp_path), display_name="urdf/r.urdf.xacro")
    err = info.value
    chain = "urdf/r.urdf.xacro -> urdf/a.xacro -> urdf/b.xacro -> urdf/a.xacro"
    assert err.title == f"urdf/r.urdf.xacro includes itself through a cycle: {chain}"
    assert err.file == "urdf/b.xacro" and "urdf/b.xacro" in err.how
    # a file that includes itself
    top = make(tmp_path / "self", '<xacro:include filename="r.urdf.xacro"/>')
    with pytest.raises(XacroError, match="cycle: urdf/r.urdf.xacro -> urdf/r.urdf.xacro\n"):
        expand(top, pp_for(tmp_path / "self"), display_name="urdf/r.urdf.xacro")


def test_a_macro_that_calls_itself_is_named(tmp_path):
    top = make(tmp_path, '<xacro:macro name="arm"><xacro:arm/></xacro:macro><xacro:arm/>')
    with pytest.raises(XacroError) as info:
        expand(top, pp_for(tmp_path), display_name="urdf/r.urdf.xacro")
    assert "The macro 'arm' calls itself" in info.value.why


def test_the_readme_gives_the_limits_the_code_holds():
    from conftest import ROOT
    from plem_runtime.description.bounded_read import size_text
    from plem_runtime.description.compat import MAX_COMPAT_BYTES
    from plem_runtime.description.package_path import MAX_PACKAGE_XML_BYTES

    readme = (ROOT / "README.md").read_text()
    section = readme.split("### Limits of a description", 1)[1].split("\n## ", 1)[0]
    rows = dict(line.strip("|").rsplit("|", 1) for line in section.splitlines()
                if line.startswith("| ") and "---" not in line)
    got = {k.strip(): v.strip() for k, v in rows.items()}
    d = Limits()
    assert got == {
        "Limit": "Value",
        "one xacro or URDF file (the top file and every include)": size_text(d.file_bytes),
        "one YAML file read through `xacro.load_yaml`": size_text(d.yaml_bytes),
        "one YAML document with its aliases expanded (an alias bomb)": f"{d.yaml_nodes} nodes",
        "all files read in one expansion together": size_text(d.total_bytes),
        "XML elements evaluated in one expansion": str(d.elements),
        "characters of evaluated text in one expansion": size_text(d.text_chars),
        "wall-clock time of one expansion": f"{d.seconds:g} s",
        "`PLEM_COMPAT_VERSION`": size_text(MAX_COMPAT_BYTES),
        "`package.xml`": size_text(MAX_PACKAGE_XML_BYTES),
    }
