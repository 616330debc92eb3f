"""Dispatch of a bus subscriber's messages by kind (no Zenoh here: the dashboard's view and the
recorder use it without a session)."""


class Listener:
    """A subscriber of the run's bus that hands each message to the method its kind names in
    ``HANDLERS`` (message kind -> method name; the method takes the message)."""

    HANDLERS: dict[str, str] = {}

    def on_message(self, kind: str, msg) -> bool:
        """Hand ``msg`` to its kind's handler; False if this listener has none for that kind."""
        name = self.HANDLERS.get(kind)
        if name is None:
            return False
        getattr(self, name)(msg)
        return True
