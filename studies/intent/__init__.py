"""The intent model's offline tools: dataset recording (`dataset`), its file format (`data`), training
(`train`) and evaluation (`evaluate`); each command runs as ``python -m studies.intent.<name>``."""
