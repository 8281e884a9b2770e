"""Task parsing: the plan schema and its validation, and the embedded rule-based planner.

The catalogues below mirror the six benchmark scenes (names, aliases, regions, grasp region first) but are
built here, so these tests do not depend on the task files' exact wording; block-placement uses the real one.
"""

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dualmanip.errors import PlanningError, PlanValidationError, UnknownNameError
from dualmanip.scene import Catalogue, ObjectEntry, Region
from dualmanip.semantic.embedded_planner import EmbeddedPlanner
from dualmanip.semantic.plan import Plan, Stage, plan_json_schema, validate_plan
from dualmanip.semantic.planner import PLANNERS, Planner, get_planner
from dualmanip.sim.tasks.block_placement import BlockPlacement


def obj(name, aliases, kind, manipulable, regions=(), description=""):
    body = name.replace(" ", "_")
    regs = tuple(Region(r, d, (body,)) for r, d in regions)
    return ObjectEntry(
        name=name,
        aliases=tuple(aliases),
        bodies=(body,),
        root_body=body,
        kind=kind,
        manipulable=manipulable,
        regions=regs,
        description=description,
    )


CHASSIS = obj(
    "pc chassis",
    ["chassis", "pc case", "computer case", "case", "motherboard"],
    "fixture",
    False,
    [
        ("RAM slot", "the RAM (memory) slot on the motherboard"),
        ("PCIe slot", "the PCIe x16 slot for the graphics card"),
        ("fan mount", "the mounting frame for the cooling fan"),
    ],
    "an open PC case with a motherboard",
)
SNAKE = Catalogue(
    (
        obj(
            "soft snake",
            ["snake", "toy snake", "snake toy", "plush snake", "rubber snake"],
            "deformable",
            True,
            [("middle", "the middle of the snake's body"), ("head", "the snake's head"), ("tail", "the snake's tail")],
            "a soft toy snake",
        ),
        obj("bowl", ["dish", "basin"], "fixture", False, [("inside", "the inside of the bowl")], "a round bowl"),
    )
)
TOY = Catalogue(
    (
        obj(
            "ultraman toy",
            ["ultraman", "ultraman figure", "ultraman figurine", "action figure"],
            "articulated",
            True,
            [("torso", "the toy's torso"), ("head", "its head"), ("arms", "its arms"), ("legs", "its legs")],
        ),
        obj("monster", ["monster figurine", "monster toy", "kaiju"], "rigid", False),
        obj("astronaut", ["astronaut figurine", "astronaut toy", "spaceman"], "rigid", False),
    )
)
BLOCK = BlockPlacement().catalogue()
RAM = Catalogue(
    (
        obj(
            "ram module",
            ["ram", "memory module", "ram stick", "memory stick", "dimm", "memory"],
            "rigid",
            True,
            [("top edge", "the top edge of the module"), ("contacts", "the gold edge contacts")],
        ),
        CHASSIS,
    )
)
GPU = Catalogue(
    (
        obj(
            "graphics card",
            ["gpu", "video card", "graphics board"],
            "rigid",
            True,
            [("top edge", "the top edge of the card"), ("edge connector", "the PCIe edge connector")],
        ),
        CHASSIS,
    )
)
FAN = Catalogue(
    (obj("cooling fan", ["fan", "case fan"], "rigid", True, [("frame", "the square frame of the fan")]), CHASSIS)
)

SCENES = {"snake": SNAKE, "toy": TOY, "block": BLOCK, "ram": RAM, "gpu": GPU, "fan": FAN}

# instruction: "scene | action | active | passive objects | grasp region | passive regions" (blank: see tests)
PAPER_TOY = "position an Ultraman toy between the monster and astronaut figurines"
PAPER = {
    "put a soft snake into a bowl": "snake | place | soft snake | bowl | middle | inside",
    PAPER_TOY: ("toy | position_between | ultraman toy | monster, astronaut | torso |"),
    "place a block fish into a bucket": "block | place | block fish | bucket | body | opening",
    "insert the memory module into the RAM slot": "ram | insert | ram module | pc chassis | top edge | RAM slot",
    "insert the graphics card into the PCIe slot": "gpu | insert | graphics card | pc chassis | top edge | PCIe slot",
    "place the cooling fan on its mounting location": "fan | place | cooling fan | pc chassis | frame | fan mount",
}

# Held-out rewordings; a blank grasp region means the object's first one, a blank passive region is not checked.
REWORDINGS = {
    "drop the toy snake in the bowl": "snake | place | soft snake | bowl",
    "could you put the snake into the bowl please": "snake | place | soft snake | bowl",
    "Pick up the soft snake by its middle and place it in the bowl.": "snake | place | soft snake | bowl | middle",
    "grab the snake by the head and drop it into the dish": "snake | place | soft snake | bowl | head",
    "move the rubber snake to the bowl": "snake | place | soft snake | bowl",
    "lay the snake inside the bowl": "snake | place | soft snake | bowl",
    "the snake goes in the bowl": "snake | place | soft snake | bowl",
    "please transfer the plush snake into the basin": "snake | place | soft snake | bowl",
    "put the snkae in the bowl": "snake | place | soft snake | bowl",
    "Robot, take the snake by its tail and then carefully put it into the bowl": (
        "snake | place | soft snake | bowl | tail"
    ),
    "stand the ultraman between the astronaut and the monster": (
        "toy | position_between | ultraman toy | astronaut, monster"
    ),
    "put the Ultraman figure in between the monster and the astronaut": (
        "toy | position_between | ultraman toy | monster, astronaut"
    ),
    "place ultraman between the monster toy and the astronaut toy": (
        "toy | position_between | ultraman toy | monster, astronaut"
    ),
    "move the ultraman so that it stands between the monster and the astronaut": (
        "toy | position_between | ultraman toy | monster, astronaut"
    ),
    "pick up the ultraman by its torso and set it between the astronaut and monster figurines": (
        "toy | position_between | ultraman toy | astronaut, monster | torso"
    ),
    "Ultraman goes between the monster and the astronaut": "toy | position_between | ultraman toy | monster, astronaut",
    "put the toy in position between the kaiju and the spaceman": (
        "toy | position_between | ultraman toy | monster, astronaut"
    ),
    "move the fish block to the bucket": "block | place | block fish | bucket",
    "put the wooden fish in the pail": "block | place | block fish | bucket",
    "drop the fish into the bin": "block | place | block fish | bucket",
    "toss the block fish into the bucket": "block | place | block fish | bucket",
    "grab the fish by its tail and put it in the bucket": "block | place | block fish | bucket | tail",
    "place the fish inside the container": "block | place | block fish | bucket",
    "get the fish into the bucket": "block | place | block fish | bucket",
    "plug the RAM stick into its slot": "ram | insert | ram module | pc chassis | | RAM slot",
    "insert the memory stick into the memory slot": "ram | insert | ram module | pc chassis | | RAM slot",
    "seat the DIMM in the RAM slot": "ram | insert | ram module | pc chassis | | RAM slot",
    "put the memory module in the RAM slot": "ram | insert | ram module | pc chassis | | RAM slot",
    "could you slot the ram into the motherboard": "ram | insert | ram module | pc chassis | | RAM slot",
    "push the RAM module into the slot on the motherboard": "ram | insert | ram module | pc chassis | | RAM slot",
    "insert the GPU into the PCIe slot": "gpu | insert | graphics card | pc chassis | | PCIe slot",
    "plug the video card into the PCI-e slot": "gpu | insert | graphics card | pc chassis | | PCIe slot",
    "slot the graphics card into the chassis": "gpu | insert | graphics card | pc chassis | | PCIe slot",
    "install the graphics card in its slot": "gpu | insert | graphics card | pc chassis | | PCIe slot",
    "mount the fan on the chassis fan mount": "fan | place | cooling fan | pc chassis | | fan mount",
    "attach the cooling fan to its mount": "fan | place | cooling fan | pc chassis | | fan mount",
    "put the case fan on the fan mount": "fan | place | cooling fan | pc chassis | | fan mount",
    "fix the fan onto the mounting location on the chassis": "fan | place | cooling fan | pc chassis | | fan mount",
    "fit the cooling fan onto the chassis": "fan | place | cooling fan | pc chassis | | fan mount",
    "the fan should be mounted on the chassis": "fan | place | cooling fan | pc chassis | | fan mount",
}


def expected(row: str) -> tuple[Catalogue, str, str, tuple[str, ...], str, tuple[str, ...]]:
    """(catalogue, action, active, passive names, grasp region, passive regions) from a table row."""
    scene, action, active, passive, grasp, where = ([*(c.strip() for c in row.split("|")), "", ""])[:6]
    cat = SCENES[scene]
    names = tuple(passive.split(", "))
    return (
        cat,
        action,
        active,
        names,
        grasp or cat.get(active).regions[0].name,
        tuple(where.split(", ") if where else ()),
    )


NONSENSE = [
    ("dance", SNAKE, "could not find an action verb"),
    ("", SNAKE, "empty"),
    ("   ?!  ", SNAKE, "empty"),
    ("asdf qwer", SNAKE, "could not find an action verb"),
    ("put the banana in the bowl", SNAKE, "no object in the scene matches 'the banana'; objects: soft snake, bowl"),
    ("put the snake in the banana", SNAKE, "no object in the scene matches 'the banana'"),
    ("put the snake", SNAKE, "not where"),
    ("put it in the bowl", SNAKE, "'it' does not say which object"),
    ("put the snake next to the bowl", SNAKE, "'next to' is not a relation"),
    ("put the snake in the snake", SNAKE, "is the object being moved"),
    ("put the bowl into the snake", SNAKE, "'bowl' is a fixture the robot does not move"),
    ("grab the snake by its fin", SNAKE, "has no part matching 'its fin'"),
    ("put the snake in the bowl and then pick up the bowl", SNAKE, "more than one manipulation"),
    ("position the ultraman between the monster", TOY, "'between' needs two objects"),
    ("position the ultraman between the monster and the monster toy", TOY, "both sides of 'between'"),
]


def stage_names(plan: Plan) -> tuple[str, str, tuple[str, ...]]:
    last = plan.stages[-1]
    return last.action, last.active.name, last.passive_names


@pytest.mark.parametrize("text", PAPER)
def test_the_six_paper_instructions_parse_into_grasp_then_move(text):
    cat, action, active, passive, grasp, regions = expected(PAPER[text])
    plan = EmbeddedPlanner().plan(text, cat)
    assert [s.action for s in plan.stages] == ["grasp", action]
    g, move = plan.stages
    assert (g.active.name, g.active.region, g.passive) == (active, grasp, ())
    assert (move.active.name, move.passive_names) == (active, passive)
    assert tuple(p.region for p in move.passive) == (regions or (None,) * len(passive))
    assert plan.planner == "embedded" and plan.instruction == text and 0 <= plan.latency_s < 1.0
    assert g.active.description  # filled from the catalogue for the segmenter's prompt


def test_held_out_rewordings_parse_rate(capsys):
    planner, wrong = EmbeddedPlanner(), []
    for text, row in REWORDINGS.items():
        cat, action, active, passive, grasp, regions = expected(row)
        try:
            plan = planner.plan(text, cat)
        except PlanningError as e:
            wrong.append(f"{text!r}: {e}")
            continue
        ok = stage_names(plan) == (action, active, passive) and plan.stages[0].active.region == grasp
        ok &= not regions or tuple(p.region for p in plan.stages[-1].passive) == regions
        if not ok:
            wrong.append(f"{text!r}: got {[s.describe() for s in plan.stages]}")
    rate = 1 - len(wrong) / len(REWORDINGS)
    with capsys.disabled():
        print(f"\nembedded planner parse rate on {len(REWORDINGS)} held-out rewordings: {rate:.1%}")
    assert len(REWORDINGS) >= 30
    assert not wrong, "\n".join(wrong)


def test_insertion_names_the_connector_part_of_the_active_object():
    move = EmbeddedPlanner().plan("insert the memory module into the RAM slot", RAM).stages[1]
    assert move.active.region == "contacts"
    assert move.describe() == "insert the ram module (contacts) into the pc chassis (RAM slot)"


def test_an_object_named_like_another_objects_region_wins_when_named():
    # Catalogues may model a slot both as a chassis region and as its own fixture object.
    slot = obj("ram slot", ["memory slot", "slot"], "fixture", False, [("groove", "the slot's groove")])
    cat = Catalogue((*RAM.objects, slot))
    assert stage_names(EmbeddedPlanner().plan("insert the ram into the RAM slot", cat))[2] == ("ram slot",)
    move = EmbeddedPlanner().plan("insert the ram into the chassis RAM slot", cat).stages[1]
    assert (move.passive[0].name, move.passive[0].region) == ("pc chassis", "RAM slot")


def test_a_region_named_like_its_own_object_is_chosen_not_ambiguous():
    figurines = Catalogue(
        (
            TOY.objects[0],
            obj("monster", ["monster figurine"], "fixture", False, [("figurine", "the whole monster figurine")]),
            obj("astronaut", ["astronaut figurine"], "fixture", False, [("figurine", "the whole astronaut")]),
        )
    )
    move = EmbeddedPlanner().plan(PAPER_TOY, figurines).stages[1]
    assert [(p.name, p.region) for p in move.passive] == [("monster", "figurine"), ("astronaut", "figurine")]


def test_grasp_only_instruction_gives_one_stage_with_the_named_region():
    plan = EmbeddedPlanner().plan("grab the fish by the head", BLOCK)
    assert [(s.action, s.active.name, s.active.region) for s in plan.stages] == [("grasp", "block fish", "head")]
    assert EmbeddedPlanner().plan("pick up the snake", SNAKE).stages[0].active.region == "middle"


def test_declared_latency_is_charged_instead_of_the_measured_one():
    plan = EmbeddedPlanner(declared_latency_s=6.376).plan("put the snake in the bowl", SNAKE)
    assert plan.charged_latency_s == 6.376 and plan.latency_s < 1.0


@pytest.mark.parametrize(("text", "cat", "message"), NONSENSE, ids=[n[0] or "empty" for n in NONSENSE])
def test_nonsense_is_refused_with_a_one_line_reason(text, cat, message):
    with pytest.raises(PlanningError, match=message.replace("(", r"\(").replace(")", r"\)")) as err:
        EmbeddedPlanner().plan(text, cat)
    assert "\n" not in str(err.value)


def test_ambiguous_object_is_refused_with_the_options():
    blocks = Catalogue(
        (
            obj("red block", ["red cube"], "rigid", True, [("body", "its body")]),
            obj("blue block", ["blue cube"], "rigid", True, [("body", "its body")]),
            obj("bucket", [], "fixture", False),
        )
    )
    with pytest.raises(PlanningError, match="ambiguous.*'red block' or 'blue block'|ambiguous.*'blue block' or 'red"):
        EmbeddedPlanner().plan("put the block in the bucket", blocks)
    assert stage_names(EmbeddedPlanner().plan("put the red block in the bucket", blocks))[1] == "red block"


VOCAB_TEXT = (
    "put place insert position drop pick up grab the a and it into in on between by of snake bowl soft toy ultraman "
    "monster astronaut fish bucket ram slot pcie fan mount chassis next to , then please banana"
)
VOCAB = VOCAB_TEXT.split()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(st.text(max_size=80), st.lists(st.sampled_from(VOCAB), max_size=12).map(" ".join)))
def test_arbitrary_text_only_ever_raises_planning_error(text):
    for cat in (SNAKE, TOY, FAN):
        try:
            plan = EmbeddedPlanner().plan(text, cat)
        except PlanningError as e:
            assert str(e) and "\n" not in str(e)
        else:
            assert plan.stages[0].action == "grasp"


# ---- the plan schema and validate_plan -------------------------------------------------------------------

GOOD = {
    "stages": [
        {"action": "grasp", "active": {"name": "Snake", "region": None, "description": ""}, "passive": []},
        {"action": "place", "active": {"name": "toy snake"}, "passive": [{"name": "DISH", "region": "Inside"}]},
    ]
}


def test_validate_plan_normalises_aliases_and_fills_defaults():
    plan = validate_plan(json.dumps(GOOD), SNAKE, instruction="x", planner="test", latency_s=0.5)
    assert [s.describe() for s in plan.stages] == [
        "grasp the soft snake (middle)",
        "place the soft snake in/on the bowl (inside)",
    ]
    assert plan.stages[0].active.description == "the middle of the snake's body"
    assert (plan.planner, plan.latency_s, plan.charged_latency_s) == ("test", 0.5, 0.5)
    with pytest.raises(Exception, match="frozen"):
        plan.stages[0].active.name = "bowl"  # type: ignore[misc]


def test_validate_plan_accepts_fenced_json_with_thinking_around_it():
    text = "<think>the snake goes in the bowl</think>\nHere it is:\n```json\n" + json.dumps(GOOD) + "\n```"
    assert validate_plan(text, SNAKE).stages[1].passive_names == ("bowl",)


def bad(**stage1):
    return {"stages": [GOOD["stages"][0], {**GOOD["stages"][1], **stage1}]}


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        ("{not json", "reply is not JSON"),
        ("[1, 2]", "JSON list, expected an object"),
        ('{"stages": [{"action": "grasp", "active": {"name": "snake"}, "x": NaN}]}', "NaN"),
        ("", "empty"),
        ({"stages": []}, "at least one stage"),
        (bad(passive=[{"name": "banana"}]), r"unknown object 'banana'.*objects in the scene: soft snake, bowl"),
        (bad(passive=[{"name": "bowel"}]), r"did you mean 'bowl'"),
        (bad(passive=[{"name": "bowl", "region": "rim"}]), r"'bowl' has no region 'rim'; its regions: inside"),
        (bad(action="throw"), "Input should be 'grasp', 'place', 'insert' or 'position_between'"),
        (bad(action="position_between"), r"'position_between' takes 2 passive object\(s\), got 1"),
        (bad(passive="bowl"), "valid tuple"),
        (bad(passive=[{"name": 3}]), "valid string"),
        (bad(passive=[{"name": "bowl", "colour": "red"}]), "Extra inputs are not permitted"),
        (bad(passive=[{"name": "snake"}]), "cannot be both the active and a passive"),
        ({"stages": GOOD["stages"][1:]}, "the gripper holds nothing; add a 'grasp' stage"),
        ({"stages": [{"action": "grasp", "active": {"name": "bowl"}}]}, "'bowl' is a fixture the robot does not move"),
        ({**GOOD, "latency_s": -1}, "latency_s: Input should be greater than or equal to 0"),
    ],
)
def test_validate_plan_rejects_with_the_reason(data, reason):
    with pytest.raises(PlanValidationError, match=reason) as err:
        validate_plan(data, SNAKE)
    assert "\n" not in str(err.value)


def test_a_grasp_while_holding_is_rejected():
    two = {"stages": [GOOD["stages"][0], GOOD["stages"][0]]}
    with pytest.raises(PlanValidationError, match="grasps 'soft snake' while 'soft snake' is still held"):
        validate_plan(two, SNAKE)


def test_plan_json_schema_is_strict_and_enumerates_catalogue_names():
    schema = plan_json_schema(SNAKE)

    def walk(node):
        if isinstance(node, dict):
            if node.get("type") == "object":
                assert node["additionalProperties"] is False and set(node["required"]) == set(node["properties"])
            assert "$ref" not in node and "default" not in node
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(schema)
    stage = schema["properties"]["stages"]["items"]["properties"]
    assert stage["action"]["enum"] == ["grasp", "place", "insert", "position_between"]
    assert stage["passive"]["items"]["properties"]["name"]["enum"] == ["soft snake", "bowl"]
    assert "head" in json.dumps(stage["active"]["properties"]["region"])
    assert Stage.model_validate({"action": "grasp", "active": {"name": "anything"}})  # schema-only, no catalogue


def test_registry_builds_planners_by_name_and_suggests_on_typos():
    assert set(PLANNERS) >= {"embedded", "vlm"}
    assert isinstance(get_planner("embedded"), Planner)
    with pytest.raises(UnknownNameError, match="Did you mean 'embedded'"):
        get_planner("embeded")
