"""Exceptions shared by the package."""


class InputError(ValueError):
    """Bad user input: ``field`` names the offending entry, the message says what is wrong.

    The CLI turns it into exit status 2 and one line ``error: <field>: <message>``.
    """

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")

    def __reduce__(self):
        # pickled across worker processes: rebuild from (field, message), not from the joined text
        return (type(self), (self.field, self.message))
