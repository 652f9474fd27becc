"""Getting the distractor data sets: ``csdream data davis | kinetics | list``.

* :mod:`.download`: HTTP downloads that resume a ``.part`` file, show their progress and verify
  a SHA-256; :mod:`.archive`: zip extraction into a temporary folder renamed into place when
  complete;
* :mod:`.davis`: the DAVIS 2017 trainval 480p archive (the CB presets), with a manifest of what
  was downloaded (URL, size, SHA-256, date) since DAVIS publishes no checksum;
* :mod:`.kinetics`: the clips of one Kinetics-400 class fetched with yt-dlp (:mod:`.ytdlp`) and
  cut to their annotated window (:mod:`.clips`; the GB presets), with a manifest of the clips
  found and gone;
* :mod:`.inventory`: what a folder holds (videos, frame folders) and which presets can use it.

These are the downloaders; the backgrounds that read the data are :mod:`csdream_cli.distractors`.
"""
