"""A helper module the captions stage imports relatively at top level."""
import json


def render(values, fmt):
    return json.dumps({"top": values}) if fmt == "json" else ", ".join(map(str, values))
