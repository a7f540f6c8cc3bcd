"""The lock's digest leaves out a stage's run facts (its log, and the files its declaration names), and
the verdict says what the lock says of an artifact."""
from pipeline.lockfile import artifact_digest, verdict


def manifest(**hashes):
    return {"files": {path: {"sha256": digest, "size": 1} for path, digest in hashes.items()}, "host": {}}


def test_the_digest_changes_with_a_result_file_and_not_with_a_run_fact():
    built = manifest(**{"index.html": "a", "figures/x.png": "b", "stage.log": "c"})
    rebuilt = manifest(**{"index.html": "A", "figures/x.png": "b", "stage.log": "C"})
    assert artifact_digest(built, ("index.html",)) == artifact_digest(rebuilt, ("index.html",))
    assert artifact_digest(built) != artifact_digest(rebuilt)          # undeclared, the page is a result
    other_figure = manifest(**{"index.html": "a", "figures/x.png": "B", "stage.log": "c"})
    assert artifact_digest(built, ("index.html",)) != artifact_digest(other_figure, ("index.html",))


def test_the_verdict_of_each_case():
    built = manifest(**{"a.npy": "x"})
    digest = artifact_digest(built)
    assert verdict(None, "k", built, (), "cpu").startswith("not in graspline.lock")
    assert verdict({"key": "j"}, "k", built, (), "cpu") == "key differs: k vs lock j"
    assert verdict({"key": "k"}, "k", built, (), "cpu") == "key matches (the lock records no bytes)"
    assert verdict({"key": "k", "digest": digest}, "k", None, (), "cpu").startswith("key matches (not built here")
    assert verdict({"key": "k", "digest": digest}, "k", built, (), "cpu") == "key matches, bytes match"
    assert "bytes differ" in verdict({"key": "k", "digest": "0"}, "k", built, (), "cpu")
