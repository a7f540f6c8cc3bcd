"""The self-training rounds of §10.1: train → predict the rest → accept by the rule → sheet → verdicts, until
a round accepts nothing, every unlabelled sample is decided, or `max_rounds` is reached.

`SelfTraining` holds the label table of every ingest sample, and the table changes in three places only:
`accept` (a round's new pseudo-labels), `apply` (annotators' verdicts on a round's sheet) and `finish`
(what no round decided becomes unresolved). The figures measured against the unlabelled pool's sealed
truth go to metrics only: they never feed back into training or acceptance.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from hoi.models.grasp_classifier import canonicalise
from schemas import pseudo_label as layout
from schemas.ingest import SPLITS, UNLABELLED
from schemas.taxonomy import AFFORDANCES, NUM_CLASSES
from stages.pseudo_label import cloud, evaluate, filtering, report, sheet
from stages.pseudo_label.verdicts import Verdict, VerdictError, read_round, wilson

PENDING = ""  # status of an unlabelled sample no round has decided yet
VERDICT_COUNTS = ("correct", "wrong", "unsure", "corrected", "dropped")  # a reviewed round's counts


@dataclasses.dataclass
class Labels:
    """The output table's columns over all ingest samples, updated round by round."""

    label: np.ndarray       # (n,) int64
    status: np.ndarray      # (n,) object: STATUSES or PENDING
    confidence: np.ndarray  # (n,) float32
    round: np.ndarray       # (n,) int64

    @classmethod
    def start(cls, samples: cloud.Samples) -> "Labels":
        labelled = samples.pool == "labelled"
        return cls(np.where(labelled, samples.label, UNLABELLED),
                   np.where(labelled, "labelled", PENDING).astype(object),
                   np.where(labelled, 1.0, 0.0).astype(np.float32), np.where(labelled, 0, -1).astype(np.int64))

    def accepted(self, among: np.ndarray) -> np.ndarray:
        return among[np.isin(self.status[among], ("pseudo", "validated", "corrected"))]

    def pending(self, among: np.ndarray) -> np.ndarray:
        return among[self.status[among] == PENDING]


@dataclasses.dataclass(frozen=True)
class Round:
    """What one round did."""

    number: int
    record: dict          # its entry in rounds.json
    probs: np.ndarray     # (n, C) class probabilities of every sample under the round's classifier
    pending: np.ndarray   # the unlabelled samples still undecided when the round began
    new: np.ndarray       # those of them it accepted


@dataclasses.dataclass(frozen=True)
class Outcome:
    """What the whole run did."""

    records: list[dict]   # rounds.json's "rounds"
    probs: np.ndarray     # (n, C) under the last round's classifier
    stop: str             # why the rounds stopped


class SelfTraining:
    """The rounds of one run over the samples `run` read once, and the label table they build.

    rows: the ingest samples table's rows, for the full clouds on the sheets. truth: (len(unlabelled),)
    the sealed true labels of the unlabelled pool, for metrics only. review_files: {round: verdict file}.
    """

    def __init__(self, ctx, samples: cloud.Samples, rows: list[dict], unlabelled: np.ndarray, truth: np.ndarray,
                 review_files: dict[int, Path]):
        import torch

        from hoi.models.grasp_classifier import PointBertClassifier

        self.ctx, self.params = ctx, ctx.params
        self.samples, self.rows, self.unlabelled, self.truth = samples, rows, unlabelled, truth
        self.review_files = review_files
        self.labels = Labels.start(samples)
        self._index = {sample_id: i for i, sample_id in enumerate(samples.ids)}
        self._truth_row = {i: j for j, i in enumerate(unlabelled)}
        torch.manual_seed(ctx.torch_seed("init"))
        self.model = PointBertClassifier.from_params(self.params, NUM_CLASSES).to(
            "cuda" if torch.cuda.is_available() else "cpu")

    def run(self) -> Outcome:
        """Every round, then `finish`."""
        records, stop = [], f"reached max_rounds = {self.params.max_rounds}"
        for number in range(1, self.params.max_rounds + 1):
            last = self.one_round(number)
            records.append(last.record)
            if not len(last.new):
                stop = "no new sample accepted"
                break
            if not len(self.labels.pending(self.unlabelled)):
                stop = "every unlabelled sample decided"
                break
        self.finish(len(records), stop)
        return Outcome(records, last.probs, stop)

    def one_round(self, number: int) -> Round:
        """Train, predict every sample, accept the pending ones the rule passes, write their sheet and apply
        its verdicts if they have come back."""
        from stages.pseudo_label.train import predict

        started = time.perf_counter()
        record = {"round": number, **self._train(number)}
        probs = predict(self.model, self.samples.neighbourhoods, self.samples.centres, self.params.eval_batch_size)
        val = self.samples.where("labelled", "val")
        limits = filtering.thresholds(self.params, NUM_CLASSES, probs[val], self.samples.label[val])
        pending = self.labels.pending(self.unlabelled)
        new = pending[filtering.accept(probs[pending], limits)]
        self.accept(number, pending, new, probs)
        items = self._write_sheet(number, new)
        record.update(accepted_new=int(len(new)), sheet_items=len(items), verdicts=self._review(number, items),
                      thresholds=[_threshold_record(c, limit) for c, limit in enumerate(limits)])
        # the round's time is a fact of this run (a resumed round takes less): the manifest's timings, not rounds.json
        seconds = self.ctx.timings[f"round{number}_seconds"] = round(time.perf_counter() - started, 1)
        result = Round(number, record, probs, pending, new)
        self._put_round_metrics(result)
        self.ctx.log(f"round {number}: accepted {len(new)} of {len(pending)} pending; coverage "
                     f"{self.ctx.metrics[f'round{number}_coverage']:.3f}; {seconds:.0f} s")
        return result

    def _train(self, number: int) -> dict:
        """Round 1 from scratch, later rounds warm-started, on the labelled train split and every sample accepted
        so far; returns the round's record of it."""
        from stages.pseudo_label.train import train_round

        params = self.params
        train_idx = np.concatenate([self.samples.where("labelled", "train"), self.labels.accepted(self.unlabelled)])
        epochs = params.epochs if number == 1 else params.round_epochs
        self.ctx.log(f"round {number}: training on {len(train_idx)} samples for {epochs} epochs")
        fit = {}
        if epochs:
            fit = train_round(self.model, self.samples.neighbourhoods[train_idx], self.samples.centres[train_idx],
                              self.labels.label[train_idx], epochs, params,
                              self.ctx.checkpointer(f"round-{number}", params.checkpoint_every),
                              self.ctx.torch_seed("train", number), self.ctx.log)
            self.ctx.timings[f"round{number}_resumed_from_step"] = fit.pop("resumed_from_step")  # a fact of this run
        return {"train_samples": int(len(train_idx)), "epochs": epochs, **fit}

    def accept(self, number: int, pending: np.ndarray, new: np.ndarray, probs: np.ndarray) -> None:
        """Round `number`'s pseudo-labels: the top class of each newly accepted sample. Every pending sample
        takes this round's confidence, so one that stays pending to the end shows the last round's."""
        self.labels.label[new], self.labels.status[new] = probs[new].argmax(1), "pseudo"
        self.labels.confidence[pending], self.labels.round[new] = probs[pending].max(1), number

    def apply(self, verdicts: list[Verdict]) -> dict[str, int]:
        """An annotator round: correct → validated; wrong + class → corrected; wrong without class → dropped
        (unresolved, so no later round accepts it again); unsure → kept. Returns the VERDICT_COUNTS."""
        labels, counts = self.labels, dict.fromkeys(VERDICT_COUNTS, 0)
        for verdict in verdicts:
            i = self._index[verdict.sample_id]
            counts[verdict.verdict] += 1
            if verdict.verdict == "correct":
                labels.status[i] = "validated"
            elif verdict.verdict == "wrong" and verdict.corrected_label is not None:
                labels.label[i], labels.status[i] = verdict.corrected_label, "corrected"
                counts["corrected"] += 1
            elif verdict.verdict == "wrong":
                labels.label[i], labels.status[i], labels.round[i] = UNLABELLED, "unresolved", -1
                counts["dropped"] += 1
        return counts

    def finish(self, rounds: int, stop: str) -> None:
        """Close the run: verdict files for rounds it did not have are an error (they cannot come from its
        sheets), and the samples no round decided become unresolved."""
        extra = sorted(number for number in self.review_files if number > rounds)
        if extra:
            raise VerdictError(f"{self.review_files[extra[0]]}: there is no round {extra[0]}; this run had "
                               f"{rounds} round(s) ({stop})")
        self.labels.status[self.labels.pending(self.unlabelled)] = "unresolved"

    def _write_sheet(self, number: int, new: np.ndarray) -> dict[str, int]:
        """Sheet of up to `sheet_size` of the round's accepted samples, drawn at random; {sample_id: predicted}."""
        if not len(new):
            return {}
        size = min(self.params.sheet_size, len(new))
        picked = self.ctx.rng("sheet", number).choice(new, size, replace=False)  # seeded, in random order
        ingest = self.ctx.upstream["ingest"].path
        full = [canonicalise(*joint) for joint in cloud.joint_clouds(ingest, [self.rows[i] for i in picked])]
        items = sheet.make_items([self.samples.ids[i] for i in picked], [self.samples.category[i] for i in picked],
                                 self.labels.label[picked], self.labels.confidence[picked], full,
                                 self.params.sheet_image_px)
        html_path = self.ctx.out / layout.SHEET_HTML.format(round=number)
        html_path.parent.mkdir(parents=True, exist_ok=True)
        sheet.write_html(html_path, items, number, "graspline pseudo_label validation sheet")
        sheet.write_csv_template(self.ctx.out / layout.SHEET_CSV.format(round=number), items)
        return {item.sample_id: item.predicted for item in items}

    def _review(self, number: int, sheet_items: dict[str, int]) -> dict:
        """Round `number`'s verdict file applied; its record for rounds.json ({} while there is none)."""
        path = self.review_files.get(number)
        if not path:
            return {}
        verdicts = read_round(path, sheet_items)
        counts = self.apply(verdicts)
        judged = counts["correct"] + counts["wrong"]
        low, high = wilson(counts["correct"], judged)
        return {"file": path.name, "annotators": sorted({verdict.annotator for verdict in verdicts}), **counts,
                "validated_precision": counts["correct"] / judged if judged else 0.0,
                "wilson95_low": low, "wilson95_high": high}

    def _put_round_metrics(self, result: Round) -> None:
        metrics, prefix, record = self.ctx.metrics, f"round{result.number}_", result.record
        metrics[prefix + "train_samples"] = record["train_samples"]
        metrics[prefix + "accepted_new"] = len(result.new)
        self._put_figures(prefix, result.probs, accepted_name="accepted_total")
        for c, threshold in enumerate(record["thresholds"]):
            metrics[f"{prefix}threshold_class{c}"] = threshold["value"]
            metrics[f"{prefix}threshold_val_n_class{c}"] = threshold["n"]
        _put(metrics, prefix + "precision_new", evaluate.precision(result.probs[result.new].argmax(1),
                                                                   self._truth_of(result.new)))
        review = record["verdicts"]
        if review:
            for name in VERDICT_COUNTS:
                metrics[f"{prefix}verdicts_{name}"] = review[name]
            for name in ("validated_precision", "wilson95_low", "wilson95_high"):
                metrics[prefix + name] = review[name]

    def put_final_metrics(self, outcome: Outcome) -> None:
        metrics, samples, probs = self.ctx.metrics, self.samples, outcome.probs
        metrics["rounds"] = len(outcome.records)
        self._put_figures("", probs, accepted_name="accepted")
        for split in SPLITS:
            metrics[f"samples_{split}"] = len(samples.where("labelled", split))
        test = samples.where("labelled", "test")
        for c, recall in report.recall_per_class(report.confusion(samples.label[test], probs[test].argmax(1))).items():
            metrics[f"recall_test_class{c}"] = recall
        metrics["unlabelled"] = len(self.unlabelled)
        metrics["unresolved"] = int((self.labels.status[self.unlabelled] == "unresolved").sum())
        # the rule compared with accepting everything: round 1's classifier labelling the whole pool
        metrics["baseline_accept_all_coverage"] = 1.0 if len(self.unlabelled) else 0.0
        _put(metrics, "baseline_accept_all_precision", metrics.get("round1_precision_all_predictions"))
        for status in layout.STATUSES:
            metrics[f"status_{status}"] = int((self.labels.status == status).sum())

    def _put_figures(self, prefix: str, probs: np.ndarray, accepted_name: str) -> None:
        """The figures of a round (prefix `round<k>_`) and of the whole run (no prefix), as the labels stand:
        the classifier's accuracy on each labelled split, and how much of the unlabelled pool is accepted
        (`accepted_name`: a round also counts its new ones) and how much of it is right."""
        metrics, accepted = self.ctx.metrics, self.labels.accepted(self.unlabelled)
        for split in SPLITS:
            idx = self.samples.where("labelled", split)
            _put(metrics, f"{prefix}accuracy_{split}", report.accuracy(self.samples.label[idx], probs[idx].argmax(1)))
        metrics[prefix + accepted_name] = len(accepted)
        metrics[prefix + "coverage"] = len(accepted) / max(len(self.unlabelled), 1)
        _put(metrics, prefix + "precision_accepted",
             evaluate.precision(self.labels.label[accepted], self._truth_of(accepted)))
        _put(metrics, prefix + "precision_all_predictions",
             evaluate.precision(probs[self.unlabelled].argmax(1), self.truth))

    def _truth_of(self, idx: np.ndarray) -> np.ndarray:
        """The sealed true labels of the given unlabelled samples."""
        return self.truth[[self._truth_row[i] for i in idx]]


def _threshold_record(c: int, limit: filtering.Threshold) -> dict:
    """JSON of class c's threshold: undefined mean/std (non-sigma sources) become null."""
    return {"class": c, "name": AFFORDANCES[c], "value": limit.value, "source": limit.source, "n": limit.n,
            "mean": None if np.isnan(limit.mean) else limit.mean, "std": None if np.isnan(limit.std) else limit.std}


def _put(metrics: dict, name: str, value) -> None:
    """Set a metric unless it is undefined (None: an empty split or no accepted sample)."""
    if value is not None:
        metrics[name] = value
