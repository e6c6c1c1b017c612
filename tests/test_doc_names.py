"""The design notes name only what exists: every `package/module.name` that
docs/architecture.md and README.md's layout section write (e.g.
`diagrams/loop_builder.build_loop`, `systems/robot_model.JOINTS`) is imported and looked up,
so a renamed or deleted function fails here, not in a reader's hands."""
import importlib
import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("apps", "common", "diagrams", "policies", "systems")
# a path into one of the packages, then a dotted name: diagrams/loop_builder.build_loop,
# diagrams/scenario.SeikoWeights, policies/methods/flow.METHOD.kinds
REFERENCE = re.compile(r"(?<![\w/.])((?:%s)(?:/\w+)+)((?:\.[A-Za-z_]\w*)+)" % "|".join(PACKAGES))
# what follows a file's name is its extension, not an attribute
EXTENSIONS = {"py", "md", "yaml", "yml", "json", "jsonl", "txt", "sdf", "urdf", "xml", "obj",
              "png", "mp4", "parquet", "npz", "pt", "sh"}


def _readme_layout() -> str:
    """README.md from its "## Layout" heading to the next second-level heading."""
    text = (ROOT / "README.md").read_text()
    start = text.index("\n## Layout")
    end = text.find("\n## ", start + 1)
    return text[start:end if end > 0 else None]


def references(text: str) -> list[tuple[str, str]]:
    """[(module, dotted attribute)] in order of appearance, e.g. ("diagrams.station", "MakeStation")."""
    found = []
    for path, dotted in REFERENCE.findall(text):
        names = dotted[1:].split(".")
        if names[0] in EXTENSIONS:
            continue
        found.append((path.replace("/", "."), ".".join(names)))
    return found


def missing(refs) -> list[str]:
    """The references whose module does not import or lacks the attribute, as written."""
    bad = []
    for module, dotted in dict.fromkeys(refs):
        written = f"{module.replace('.', '/')}.{dotted}"
        try:
            obj = importlib.import_module(module)
        except ModuleNotFoundError as e:
            bad.append(f"{written} (no module {e.name})")
            continue
        for name in dotted.split("."):
            if not hasattr(obj, name):
                bad.append(f"{written} ({type(obj).__name__} {getattr(obj, '__name__', obj)!s} "
                           f"has no {name})")
                break
            obj = getattr(obj, name)
    return bad


def test_the_pattern_reads_names_not_files():
    text = ("`diagrams/loop_builder.build_loop(scenario)`, diagrams/station.py, "
            "`systems/robot_model.JOINTS`. See policies/methods/flow.METHOD.kinds; "
            "models/talos/talos.sdf and ../shared/tools/figures are not modules.")
    assert references(text) == [("diagrams.loop_builder", "build_loop"),
                                ("systems.robot_model", "JOINTS"),
                                ("policies.methods.flow", "METHOD.kinds")]


def test_a_wrong_name_is_reported():
    bad = missing(references("diagrams/loop.build_loop and diagrams/station.MakeStationn "
                             "and diagrams/station.MakeStation"))
    assert bad == ["diagrams/loop.build_loop (no module diagrams.loop)",
                   "diagrams/station.MakeStationn (module diagrams.station has no MakeStationn)"]


def test_docs_name_only_what_exists():
    refs = references((ROOT / "docs" / "architecture.md").read_text()) + references(_readme_layout())
    assert len(refs) >= 10, "the pattern found almost no names: has the notes' style changed?"
    bad = missing(refs)
    assert not bad, "docs name what does not exist:\n  " + "\n  ".join(bad)
