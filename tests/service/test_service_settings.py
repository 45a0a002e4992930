"""Settings come from DOCKANYWHERE_* variables, with checked values and derived default URLs."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from dockanywhere.service.settings import GiB, MiB, Settings, get_settings
from pydantic import ValidationError


@pytest.fixture(autouse=True)
def clean_env(monkeypatch):
    for name in list(os.environ):
        if name.startswith("DOCKANYWHERE_"):
            monkeypatch.delenv(name)
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()


def test_defaults(tmp_path: Path):
    s = Settings(data_dir=tmp_path)
    assert s.api_tokens == [] and s.redis_url is None and s.s3_region == "us-east-1"
    assert (s.max_upload_bytes, s.max_unzipped_bytes, s.max_zip_entries) == (2 * GiB, 8 * GiB, 200_000)
    assert (s.s3_multipart_threshold_bytes, s.s3_multipart_chunk_bytes) == (8 * MiB, 8 * MiB)
    assert (s.presign_expiry_s, s.job_soft_time_limit_s, s.broker_visibility_timeout_s) == (3600, 3600, 3600)
    # the fault tests run these at a fifth (tests/service/api/conftest.py, QUICK_RECOVERY)
    assert (s.heartbeat_interval_s, s.heartbeat_stale_s, s.reaper_interval_s) == (5.0, 30.0, 5.0)
    assert s.resolved_storage_url() == f"file://{tmp_path}/store"
    assert s.resolved_database_url() == f"sqlite:///{tmp_path}/dockanywhere.db"
    assert Settings().data_dir == Path.home() / ".dockanywhere"


def test_environment(monkeypatch, tmp_path: Path):
    monkeypatch.setenv("DOCKANYWHERE_API_TOKENS", " tok-a, tok-b ,,tok-c ")
    monkeypatch.setenv("DOCKANYWHERE_STORAGE_URL", "s3://bucket/prefix")
    monkeypatch.setenv("DOCKANYWHERE_S3_ENDPOINT_URL", "http://127.0.0.1:9000")
    monkeypatch.setenv("DOCKANYWHERE_DATABASE_URL", "postgresql://postgres@127.0.0.1:5432/test")
    monkeypatch.setenv("DOCKANYWHERE_REDIS_URL", "redis://127.0.0.1:6379/0")
    monkeypatch.setenv("DOCKANYWHERE_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("DOCKANYWHERE_MAX_ZIP_ENTRIES", "5000")
    s = get_settings()
    assert s.api_tokens == ["tok-a", "tok-b", "tok-c"]
    assert s.resolved_storage_url() == "s3://bucket/prefix"
    assert s.resolved_database_url() == "postgresql://postgres@127.0.0.1:5432/test"
    assert s.max_zip_entries == 5000 and s.data_dir == tmp_path
    assert get_settings() is s  # cached
    monkeypatch.setenv("DOCKANYWHERE_API_TOKENS", "")
    assert get_settings().api_tokens == ["tok-a", "tok-b", "tok-c"]
    get_settings.cache_clear()
    assert get_settings().api_tokens == []
    monkeypatch.setenv("DOCKANYWHERE_API_TOKENS", '["json-a", " json-b "]')
    get_settings.cache_clear()
    assert get_settings().api_tokens == ["json-a", "json-b"]


def test_relative_data_dir_becomes_absolute(monkeypatch, tmp_path: Path):
    monkeypatch.chdir(tmp_path)
    s = Settings(data_dir="state")
    assert s.data_dir == tmp_path / "state"
    assert s.resolved_storage_url().startswith("file:///")


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("max_upload_bytes", 0, "positive"),
        ("max_unzipped_bytes", -1, "positive"),
        ("max_zip_entries", 0, "positive"),
        ("job_soft_time_limit_s", 0, "positive"),
        ("broker_visibility_timeout_s", -5, "positive"),
        ("s3_multipart_threshold_bytes", 0, "positive"),
        ("s3_multipart_chunk_bytes", 1 * MiB, "between 5 MiB and 5 GiB"),
        ("presign_expiry_s", 8 * 24 * 3600, "at most"),
        ("storage_url", "ftp://host/dir", "file:// or s3://"),
        ("storage_url", "s3:///no-bucket", "needs a bucket"),
        ("storage_url", "file:relative", "absolute path"),
        ("database_url", "mysql://u@h/db", "sqlite or postgresql"),
        ("redis_url", "http://host", "scheme must be one of"),
        ("s3_endpoint_url", "127.0.0.1:9000", "http:// or https://"),
        ("s3_public_endpoint_url", "ftp://x", "http:// or https://"),
    ],
)
def test_invalid_values(field: str, value, message: str):
    with pytest.raises(ValidationError, match=message) as info:
        Settings(**{field: value})
    assert info.value.errors()[0]["loc"] == (field,)


def test_invalid_environment_names_the_variable(monkeypatch):
    from dockanywhere.service.settings import SettingsError

    monkeypatch.setenv("DOCKANYWHERE_MAX_UPLOAD_BYTES", "-3")
    with pytest.raises(SettingsError) as info:
        get_settings()
    assert str(info.value) == "DOCKANYWHERE_MAX_UPLOAD_BYTES: must be a positive integer, got -3"


def test_accepted_urls():
    s = Settings(
        storage_url="file:///srv/store",
        database_url="postgresql+psycopg://u@db/x",
        redis_url="rediss://cache:6380/1",
        s3_endpoint_url="https://s3.example.com",
    )
    assert s.resolved_storage_url() == "file:///srv/store"
    assert Settings(database_url="sqlite:////tmp/x.db").resolved_database_url() == "sqlite:////tmp/x.db"


def test_serve_prints_the_bad_setting_in_one_line(monkeypatch, capsys):
    from dockanywhere.core.cli import main
    from dockanywhere.service.settings import get_settings

    monkeypatch.setenv("DOCKANYWHERE_HEARTBEAT_STALE_S", "1")
    get_settings.cache_clear()
    try:
        assert main(["serve"]) == 2
    finally:
        get_settings.cache_clear()
    err = capsys.readouterr().err
    assert err.startswith(
        "dockanywhere: error: DOCKANYWHERE_HEARTBEAT_STALE_S (1.0) must be at least twice "
        "DOCKANYWHERE_HEARTBEAT_INTERVAL_S (5.0)"
    ), err
