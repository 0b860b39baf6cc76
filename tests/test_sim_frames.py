"""The simulator's frame encoder: its one-byte-order path equals cantools' encode_data to the byte."""

from __future__ import annotations

import copy

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbw_gateway.sim.frames import _MessageCodec
from tests.support_config import REPO
from tests.test_codec import _LAYOUTS_DBC

PROJECT_DBC = REPO / "dbc" / "dbw_steering.dbc"


# Both databases, loaded once for the parametrisation and the tests alike.
DATABASES = {"layouts": cantools.database.load_string(_LAYOUTS_DBC, database_format="dbc", strict=False),
             "project": cantools.database.load_file(str(PROJECT_DBC))}
MESSAGES = [(db, m.name) for db, database in DATABASES.items() for m in database.messages]


def _reference(codec: _MessageCodec) -> _MessageCodec:
    """The same codec on cantools' encode_data (the path every message took before)."""
    ref = copy.copy(codec)
    ref._pack = None
    return ref


@pytest.mark.parametrize(("db", "name"), MESSAGES)
def test_one_byte_order_takes_the_direct_path_and_mixed_orders_do_not(db, name):
    message = DATABASES[db].get_message_by_name(name)
    codec = _MessageCodec(message, db)
    mixed = len({s.byte_order for s in message.signals}) > 1
    assert (codec._pack is None) == (mixed or message.is_multiplexed() or message.is_container)


@settings(max_examples=400, deadline=None)
@given(which=st.sampled_from(MESSAGES), data=st.data())
def test_property_direct_encode_equals_cantools_encode_data(which, data):
    message = DATABASES[which[0]].get_message_by_name(which[1])
    codec = _MessageCodec(message, which[0])
    names = data.draw(st.lists(st.sampled_from([s.name for s in message.signals]), unique=True))
    # SI values in and far beyond each signal's range (the encoder clips), ints and floats, signed zeros
    values = {name: data.draw(st.one_of(st.floats(-1e5, 1e5, allow_nan=False), st.integers(-10 ** 5, 10 ** 5)))
              for name in names}
    direct, reference = _outcome(codec, values), _outcome(_reference(codec), values)
    assert direct == reference
    assert direct[0] != "ok" or len(direct[1]) == message.length


def _outcome(codec: _MessageCodec, values: dict) -> tuple[str, object]:
    """The payload, or the error's type and text (a raw value the bits cannot hold: the same one)."""
    try:
        return "ok", codec.encode(values)
    except (OverflowError, ValueError) as exc:
        return type(exc).__name__, str(exc)
