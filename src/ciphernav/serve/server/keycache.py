"""Per-session evaluation keys, kept out of each other's way in OpenFHE's global key maps.

OpenFHE stores relinearisation and rotation keys in process-global maps keyed by key tag, and
deserialising keys silently replaces whatever sits under the same tag. A client could thus
upload keys stamped with another session's tag and clobber it, and the binding offers no way
to delete one tag's keys. So this module treats its own table (tag -> key objects) as the
truth and the global maps as a mirror: to install a session's keys it empties the maps,
deserialises the upload alone (so exactly which tags it carries is visible), keeps references
to the new key objects, and rebuilds the maps from the table; removing a session rebuilds them
without it. Callers hold the server's FHE lock around every call and every evaluation.
"""

from __future__ import annotations

from ciphernav.fhe import backend


class KeyUploadError(ValueError):
    """Evaluation keys that are malformed, foreign, or miss what the model needs."""


class KeyTagInUse(KeyUploadError):
    """Keys whose tag already belongs to a live session."""


class KeyCache:
    """The evaluation keys of live sessions, by key tag."""

    def __init__(self) -> None:
        self._entries: dict[str, backend.EvalKeySet] = {}

    def __contains__(self, tag: str) -> bool:
        return tag in self._entries

    def __len__(self) -> int:
        return len(self._entries)

    def install(self, ctx: backend.Context, tag: str, mult_bytes: bytes, rotation_bytes: bytes,
                rotations: list[int]) -> None:
        """Load one session's keys; they must carry `tag` only and cover `rotations`."""
        if tag in self._entries:
            raise KeyTagInUse("these keys' tag already belongs to a live session; make a "
                              "fresh key pair per session")
        cc = ctx.cc
        backend.clear_eval_keys(cc)
        try:
            try:
                backend.eval_mult_keys_from_bytes(mult_bytes)
                backend.rotation_keys_from_bytes(rotation_bytes)
            except (backend.SerializationError, RuntimeError, MemoryError) as exc:
                raise KeyUploadError(f"evaluation keys could not be read: {exc}") from exc
            mult_tags, rot_tags = backend.loaded_key_tags(cc)
            if mult_tags != {tag} or not rot_tags <= {tag}:
                raise KeyUploadError(
                    f"evaluation keys must belong to the session's public key {tag} only; "
                    f"found relinearisation keys for {sorted(mult_tags)} and rotation keys "
                    f"for {sorted(rot_tags)}")
            entry = backend.take_eval_keys(cc, tag)
            missing, needed = backend.missing_rotation_keys(entry, rotations)
            if missing:
                raise KeyUploadError(f"rotation keys for {missing} of the model's "
                                     f"{needed} rotations are missing")
            self._entries[tag] = entry
        finally:
            self._rebuild(cc)

    def remove(self, tag: str) -> None:
        """Drop one session's keys from the table and from OpenFHE's maps."""
        entry = self._entries.pop(tag, None)
        if entry is not None:
            self._rebuild(entry.cc)

    def _rebuild(self, cc: object) -> None:
        backend.restore_eval_keys(cc, self._entries.values())
