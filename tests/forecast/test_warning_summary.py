"""The run's warning summary (forecast.simulation.warning_summary): what run.json, report.json
and the command line show."""
from forecast.simulation import MERGE_VARIANTS, Bookkeeping, warning_summary


def _book(*messages: str) -> Bookkeeping:
    book = Bookkeeping()
    for message in messages:
        book.warn(message)
    return book


def test_repeated_message_is_counted_once():
    book = _book("forcing ends early", "forcing ends early", "ice file has no thickness")
    assert warning_summary(book) == ["forcing ends early (x2)", "ice file has no thickness"]


def test_few_variants_are_listed_one_by_one():
    variants = [f"mEVP stopped at 500 iterations with error estimate {e} m/s above error tolerance 0.0003 m/s"
                for e in ("0.00108", "0.00131", "0.000412")[:MERGE_VARIANTS]]
    assert sorted(warning_summary(_book(*variants))) == sorted(variants)


def test_many_variants_merge_into_ranges():
    estimates = ["0.00108", "0.00131", "0.000412", "0.0017", "0.00108"]
    caps = ["500", "500", "500", "980", "500"]
    messages = [f"mEVP stopped at {n} iterations with error estimate {e} m/s above error tolerance 0.0003 m/s"
                for n, e in zip(caps, estimates)]
    messages += ["step of 180 s split into 2 substeps"] * 7
    # the fixed numbers (0.0003) stay as they are; each varying one becomes lowest to highest
    # (compared as numbers, not as text: 0.000412 < 0.00108 < 0.0017), counted over all variants
    assert warning_summary(_book(*messages)) == [
        "step of 180 s split into 2 substeps (x7)",
        "mEVP stopped at 500 to 980 iterations with error estimate 0.000412 to 0.0017 m/s above "
        "error tolerance 0.0003 m/s (x5)"]


def test_digits_inside_names_are_not_numbers():
    # platform names carry digits; their warnings must not merge into "JZ9 to 20-..." ranges
    names = ["JZ20-2", "JZ9-3", "JZ25-1", "SZ36-1", "CFD11-1"]
    messages = [f"platform {n} is outside the ice grid" for n in names]
    assert sorted(warning_summary(_book(*messages))) == sorted(messages)


def test_negative_and_exponent_numbers_merge():
    messages = [f"air temperature {t} C outside the expected range" for t in ("-35.5", "-41", "62.0", "1e2")]
    assert warning_summary(_book(*messages)) == ["air temperature -41 to 1e2 C outside the expected range (x4)"]


def test_a_hash_in_a_message_is_text():
    # the merge marks number slots internally; a "#" in a path must stay as it is
    messages = [f"file /data/run#{k}/ice.nc has {n} missing values" for k, n in zip((1, 2, 3, 4), (3, 5, 8, 13))]
    assert warning_summary(_book(*messages)) == ["file /data/run#1 to 4/ice.nc has 3 to 13 missing values (x4)"]
