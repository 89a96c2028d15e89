"""File > Import/Export Acclaim operators (filled in with the Acclaim importer)."""


def register():
    pass


def unregister():
    pass
