"""Checks of the files a user writes (scenarios, setups, joint maps) before they are parsed
into anything: size, encoding, YAML syntax, duplicate keys, tags. The bottom layer beside
``estimation``: it needs nothing of the package, and both ``model`` and ``logs`` use it."""
