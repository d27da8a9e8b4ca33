"""ScanNet200's class list entry by entry against ScanNet's BenchmarkScripts/ScanNet200 constants (the table below
is written out from scannet200_constants.py and scannet200_splits.py, independently of the packaged JSON), and the
ScanNet20 list."""

from __future__ import annotations

import pytest

from nvsmask3d.data.classes import ClassList

# VALID_CLASS_IDS_200 / CLASS_LABELS_200, "id:name" in the constants' order.
from nvsmask3d.datasets.registry import get_class_list

# VALID_CLASS_IDS_200 / CLASS_LABELS_200, "id:name" in the constants' order.
EXPECTED_200 = """
    1:wall | 2:chair | 3:floor | 4:table | 5:door | 6:couch | 7:cabinet | 8:shelf | 9:desk | 10:office chair |
    11:bed | 13:pillow | 14:sink | 15:picture | 16:window | 17:toilet | 18:bookshelf | 19:monitor | 21:curtain |
    22:book | 23:armchair | 24:coffee table | 26:box | 27:refrigerator | 28:lamp | 29:kitchen cabinet | 31:towel |
    32:clothes | 33:tv | 34:nightstand | 35:counter | 36:dresser | 38:stool | 39:cushion | 40:plant | 41:ceiling |
    42:bathtub | 44:end table | 45:dining table | 46:keyboard | 47:bag | 48:backpack | 49:toilet paper | 50:printer
    | 51:tv stand | 52:whiteboard | 54:blanket | 55:shower curtain | 56:trash can | 57:closet | 58:stairs |
    59:microwave | 62:stove | 63:shoe | 64:computer tower | 65:bottle | 66:bin | 67:ottoman | 68:bench | 69:board |
    70:washing machine | 71:mirror | 72:copier | 73:basket | 74:sofa chair | 75:file cabinet | 76:fan | 77:laptop |
    78:shower | 79:paper | 80:person | 82:paper towel dispenser | 84:oven | 86:blinds | 87:rack | 88:plate |
    89:blackboard | 90:piano | 93:suitcase | 95:rail | 96:radiator | 97:recycling bin | 98:container | 99:wardrobe |
    100:soap dispenser | 101:telephone | 102:bucket | 103:clock | 104:stand | 105:light | 106:laundry basket |
    107:pipe | 110:clothes dryer | 112:guitar | 115:toilet paper holder | 116:seat | 118:speaker | 120:column |
    121:bicycle | 122:ladder | 125:bathroom stall | 128:shower wall | 130:cup | 131:jacket | 132:storage bin |
    134:coffee maker | 136:dishwasher | 138:paper towel roll | 139:machine | 140:mat | 141:windowsill | 145:bar |
    148:toaster | 154:bulletin board | 155:ironing board | 156:fireplace | 157:soap dish | 159:kitchen counter |
    161:doorframe | 163:toilet paper dispenser | 165:mini fridge | 166:fire extinguisher | 168:ball | 169:hat |
    170:shower curtain rod | 177:water cooler | 180:paper cutter | 185:tray | 188:shower door | 191:pillar |
    193:ledge | 195:toaster oven | 202:mouse | 208:toilet seat cover dispenser | 213:furniture | 214:cart |
    221:storage container | 229:scale | 230:tissue box | 232:light switch | 233:crate | 242:power outlet |
    250:decoration | 261:sign | 264:projector | 276:closet door | 283:vacuum cleaner | 286:candle | 300:plunger |
    304:stuffed animal | 312:headphones | 323:dish rack | 325:broom | 331:guitar case | 342:range hood | 356:dustpan
    | 370:hair dryer | 392:water bottle | 395:handicap bar | 399:purse | 408:vent | 417:shower floor | 488:water
    pitcher | 540:mailbox | 562:bowl | 570:paper bag | 572:alarm clock | 581:music stand | 609:projector screen |
    748:divider | 776:laundry detergent | 1156:bathroom counter | 1163:object | 1164:bathroom vanity | 1165:closet
    wall | 1166:laundry hamper | 1167:bathroom stall door | 1168:ceiling light | 1169:trash bin | 1170:dumbbell |
    1171:stair rail | 1172:tube | 1173:bathroom cabinet | 1174:cd case | 1175:closet rod | 1176:coffee kettle |
    1178:structure | 1179:shower head | 1180:keyboard piano | 1181:case of water bottles | 1182:coat rack |
    1183:storage organizer | 1184:folded chair | 1185:fire alarm | 1186:power strip | 1187:calendar | 1188:poster |
    1189:potted plant | 1190:luggage | 1191:mattress
"""

# HEAD_CATS_SCANNET_200, COMMON_CATS_SCANNET_200, TAIL_CATS_SCANNET_200 (the split file's order).
EXPECTED_HEAD = """
    tv stand | curtain | blinds | shower curtain | bookshelf | tv | kitchen cabinet | pillow | lamp | dresser |
    monitor | object | ceiling | board | stove | closet wall | couch | office chair | kitchen counter | shower |
    closet | doorframe | sofa chair | mailbox | nightstand | washing machine | picture | book | sink | recycling bin
    | table | backpack | shower wall | toilet | copier | counter | stool | refrigerator | window | file cabinet |
    chair | wall | plant | coffee table | stairs | armchair | cabinet | bathroom vanity | bathroom stall | mirror |
    blackboard | trash can | stair rail | box | towel | door | clothes | whiteboard | bed | floor | bathtub | desk |
    wardrobe | clothes dryer | radiator | shelf
"""
EXPECTED_COMMON = """
    cushion | end table | dining table | keyboard | bag | toilet paper | printer | blanket | microwave | shoe |
    computer tower | bottle | bin | ottoman | bench | basket | fan | laptop | person | paper towel dispenser | oven
    | rack | piano | suitcase | rail | container | telephone | stand | light | laundry basket | pipe | seat | column
    | bicycle | ladder | jacket | storage bin | coffee maker | dishwasher | machine | mat | windowsill | bulletin
    board | fireplace | mini fridge | water cooler | shower door | pillar | ledge | furniture | cart | decoration |
    closet door | vacuum cleaner | dish rack | range hood | projector screen | divider | bathroom counter | laundry
    hamper | bathroom stall door | ceiling light | trash bin | bathroom cabinet | structure | storage organizer |
    potted plant | mattress
"""
EXPECTED_TAIL = """
    paper | plate | soap dispenser | bucket | clock | guitar | toilet paper holder | speaker | cup | paper towel
    roll | bar | toaster | ironing board | soap dish | toilet paper dispenser | fire extinguisher | ball | hat |
    shower curtain rod | paper cutter | tray | toaster oven | mouse | toilet seat cover dispenser | storage
    container | scale | tissue box | light switch | crate | power outlet | sign | projector | candle | plunger |
    stuffed animal | headphones | broom | guitar case | dustpan | hair dryer | water bottle | handicap bar | purse |
    vent | shower floor | water pitcher | bowl | paper bag | alarm clock | music stand | laundry detergent |
    dumbbell | tube | cd case | closet rod | coffee kettle | shower head | keyboard piano | case of water bottles |
    coat rack | folded chair | fire alarm | power strip | calendar | poster | luggage
"""


def _items(text: str):
    return [" ".join(item.split()) for item in text.split("|") if item.strip()]  # names wrap over lines


def test_scannet200_ids_and_names_entry_by_entry():
    expected = [(int(i), n) for i, n in (item.split(":", 1) for item in _items(EXPECTED_200))]
    assert len(expected) == 200
    c = get_class_list("scannet200")
    assert len(c.names) == len(c.ids) == 200
    for k, (want_id, want_name) in enumerate(expected):
        assert (c.ids[k], c.names[k]) == (want_id, want_name), k


def test_scannet200_evaluates_all_but_wall_and_floor():
    c = get_class_list("scannet200")
    assert len(c) == 198 and c.eval_names == tuple(n for n in c.names if n not in ("wall", "floor"))
    assert c.eval_ids[:3] == (2, 4, 5) and c.eval_names[:3] == ("chair", "table", "door")
    assert c.name_to_id["mattress"] == 1191 and c.id_to_name[1156] == "bathroom counter"


@pytest.mark.parametrize("group, text, size", [("head", EXPECTED_HEAD, 66), ("common", EXPECTED_COMMON, 68),
                                               ("tail", EXPECTED_TAIL, 66)])
def test_scannet200_head_common_tail_groups(group, text, size):
    c = get_class_list("scannet200")
    assert list(c.groups) == ["head", "common", "tail"]
    expected = _items(text)
    assert len(expected) == size
    assert set(c.groups[group]) == set(expected) and len(c.groups[group]) == size
    assert list(c.groups[group]) == [n for n in c.names if n in set(expected)]  # class-list order


def test_the_groups_cover_the_200_classes_once():
    c = get_class_list("scannet200")
    members = [n for g in c.groups.values() for n in g]
    assert sorted(members) == sorted(c.names)


def test_scannet20_is_the_18_class_list_and_others_have_no_groups():
    c20, c = get_class_list("scannet20"), get_class_list("scannet")
    assert (c20.names, c20.ids, c20.eval_ids) == (c.names, c.ids, c.eval_ids) and c20.name == "scannet20"
    assert c20.eval_ids == (3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 14, 16, 24, 28, 33, 34, 36, 39)
    assert c.groups == {} and get_class_list("replica").groups == {} and get_class_list("scannetpp").groups == {}


def test_a_group_naming_an_unknown_class_is_refused():
    with pytest.raises(ValueError, match=r"^class list x: group head names classes \['z'\] not in the label space$"):
        ClassList("x", ("a", "b"), (1, 2), ("a", "b"), groups={"head": ("a", "z")})
