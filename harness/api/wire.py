"""The observation a policy server receives over openpi's websocket protocol, and how its keys map
to the harness's cameras, state and instruction.

openpi's protocol carries one observation per ``infer`` call: a dict of numpy arrays and strings,
packed with msgpack; the server answers with a dict holding ``"actions"`` (chunk, dim). Which key
holds which camera is each server's convention, so a key map names it. Shared by the ``remote``
backbone (the client side) and ``harness serve`` (the server side), so both read one definition.

A harness server also takes *batched* requests (its metadata says ``"batched": true``): the same keys
with a leading batch axis, ``prompt`` a list, and ``BATCH_KEY`` set to the batch size; it answers
with actions (batch, chunk, dim). One request per control step instead of one per environment.
"""

from __future__ import annotations

from dataclasses import dataclass

from harness.api.errors import UsageError

BATCH_KEY = "harness/batch_size"

# openpi's LIBERO example (examples/libero/main.py): the agent-view and wrist images, LIBERO's 8-D
# proprio (end-effector position, axis-angle, gripper joints) and the instruction as ``prompt``.
KEYMAPS = ("harness", "libero")


@dataclass(frozen=True)
class KeyMap:
    """Wire keys of each camera (in the policy's camera order), of the state and of the prompt;
    ``history`` is the harness's own key prefix for the earlier frames of an observation window."""

    cameras: tuple[tuple[str, str], ...]  # (harness camera, wire key)
    state: str
    prompt: str
    history: str | None = None

    def keys(self) -> list[str]:
        return [k for _, k in self.cameras] + [self.state, self.prompt]


def keymap(spec: str, cameras: tuple[str, ...] | list[str]) -> KeyMap:
    """The key map named ``spec`` for a policy observing ``cameras``: ``harness`` (the harness's own
    keys), ``libero`` (openpi's LIBERO convention: first camera ``observation/image``, second
    ``observation/wrist_image``) or explicit pairs ``camera=key,...,state=key,prompt=key``."""
    cameras = tuple(cameras)
    if spec == "harness":
        return KeyMap(
            tuple((c, f"observation/images/{c}") for c in cameras),
            "observation/state",
            "prompt",
            history="observation/history",
        )
    if spec == "libero":
        if not 1 <= len(cameras) <= 2:
            raise UsageError(f"key map libero takes one or two cameras (image, wrist_image); got {', '.join(cameras)}")
        names = ("observation/image", "observation/wrist_image")
        return KeyMap(tuple(zip(cameras, names)), "observation/state", "prompt")
    if "=" not in spec:
        raise UsageError(
            f"unknown key map {spec!r}; valid: {', '.join(KEYMAPS)}, or pairs camera=key,...,state=key,prompt=key"
        )
    pairs: dict[str, str] = {}
    for item in spec.split(","):
        name, sep, key = item.partition("=")
        if not sep or not name.strip() or not key.strip():
            raise UsageError(f"malformed key map entry {item!r}: expected name=key")
        pairs[name.strip()] = key.strip()
    unknown = sorted(set(pairs) - {*cameras, "state", "prompt"})
    if unknown:
        raise UsageError(
            f"key map names {', '.join(unknown)}, which this policy does not observe; "
            f"valid names: {', '.join([*cameras, 'state', 'prompt'])}"
        )
    missing = [c for c in cameras if c not in pairs]
    if missing and len(missing) == len(cameras):
        raise UsageError(f"key map {spec!r} maps none of the cameras {', '.join(cameras)}")
    return KeyMap(
        tuple((c, pairs[c]) for c in cameras if c in pairs),
        pairs.get("state", "observation/state"),
        pairs.get("prompt", "prompt"),
    )
