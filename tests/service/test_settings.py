"""service.settings: defaults admit DESIGN.md's inputs, HDCONV_* variables are read and validated at boot."""

from __future__ import annotations

import os

import pydantic
import pytest

import service.main
from service.settings import BUNDLED_CHECKPOINT_DIR, Settings


@pytest.fixture
def clean_env(monkeypatch):

    for key in list(os.environ):
        if key.startswith("HDCONV_"):
            monkeypatch.delenv(key)
    return monkeypatch


class TestSettings:
    def test_defaults_admit_the_contract_inputs(self, clean_env):
        settings = Settings()
        assert settings.port == 8000
        assert settings.checkpoint_dir == BUNDLED_CHECKPOINT_DIR
        assert settings.max_body_bytes >= 64_000_000  # bodies up to 64 MB
        assert settings.max_points >= 1_000_000  # raw clouds of 1,000,000 points; 200,000 correspondences
        assert settings.max_dimension >= 32  # subspace inputs of 100,000 x 32
        assert settings.api_key is None and settings.cors_origins == []

    def test_reads_prefixed_environment_variables(self, clean_env, tmp_path):
        for name, value in {"PORT": "9001", "CHECKPOINT_DIR": str(tmp_path), "MAX_POINTS": "10",
                            "MAX_BODY_MB": "2.5", "MAX_BATCH": "4", "BATCH_DELAY_MS": "7.5", "MAX_QUEUE": "3",
                            "API_KEY": "secret", "THREADS": "2", "DEVICE": "cpu", "HOST": "0.0.0.0",
                            "CORS_ORIGINS": "https://a.example,https://b.example"}.items():
            clean_env.setenv(f"HDCONV_{name}", value)
        settings = Settings()
        assert (settings.port, settings.checkpoint_dir, settings.max_points) == (9001, tmp_path, 10)
        assert settings.max_body_bytes == 2_500_000
        assert (settings.max_batch, settings.batch_delay_ms, settings.max_queue) == (4, 7.5, 3)
        assert settings.api_key.get_secret_value() == "secret"
        assert (settings.threads, settings.device, settings.host) == (2, "cpu", "0.0.0.0")
        assert settings.cors_origins == ["https://a.example", "https://b.example"]

    @pytest.mark.parametrize(
        "name, value",
        [("PORT", "70000"), ("MAX_POINTS", "0"), ("MAX_BODY_MB", "-1"), ("MAX_BATCH", "0"),
         ("BATCH_DELAY_MS", "-5"), ("MAX_QUEUE", "0"), ("THREADS", "0"), ("DEVICE", "tpu"),
         ("API_KEY", "  "), ("CHECKPOINT_DIR", "/nonexistent/hdconv"), ("REQUEST_TIMEOUT_S", "0"),
         ("BODY_TIMEOUT_S", "0"), ("SHUTDOWN_GRACE_S", "-1"), ("LIMIT_CONCURRENCY", "0"),
         ("KEEPALIVE_TIMEOUT_S", "0"), ("MAX_CLOUD_POINTS", "0"), ("MAX_SIFT_PIXELS", "0"),
         ("MAX_BATCH_POINTS", "0")],
    )
    def test_invalid_values_fail_at_construction_naming_the_variable(self, clean_env, name, value):
        clean_env.setenv(f"HDCONV_{name}", value)
        with pytest.raises(pydantic.ValidationError, match=name.lower()):
            Settings()

    def test_keyword_arguments_override_the_environment(self, clean_env):
        clean_env.setenv("HDCONV_MAX_BATCH", "4")
        assert Settings(max_batch=2).max_batch == 2

    def test_hardening_limits_are_read_from_the_environment(self, clean_env):
        for name, value in {"BODY_TIMEOUT_S": "7.5", "SHUTDOWN_GRACE_S": "12", "LIMIT_CONCURRENCY": "33",
                            "KEEPALIVE_TIMEOUT_S": "9", "MAX_CLOUD_POINTS": "1234", "MAX_SIFT_PIXELS": "5000",
                            "MAX_BATCH_POINTS": "777", "REQUEST_TIMEOUT_S": "20"}.items():
            clean_env.setenv(f"HDCONV_{name}", value)
        settings = Settings()
        assert (settings.body_timeout_s, settings.shutdown_grace_s, settings.request_timeout_s) == (7.5, 12, 20)
        assert (settings.limit_concurrency, settings.keepalive_timeout_s) == (33, 9)
        assert (settings.max_cloud_points, settings.max_sift_pixels, settings.max_batch_points) == (1234, 5000, 777)

    def test_uvicorn_runs_with_the_concurrency_limit_and_keep_alive_timeout(self, clean_env, monkeypatch):

        seen = {}
        monkeypatch.setattr(service.main, "configure_logging", lambda level: None)
        def run(server):  # instead of serving: record the configuration, and pretend the server started
            seen["config"] = server.config
            server.started = True

        monkeypatch.setattr(service.main._DrainingServer, "run", run)
        monkeypatch.setattr(service.main.signal, "signal", lambda *args: None)  # keep pytest's own handlers
        service.main.serve(Settings(limit_concurrency=21, keepalive_timeout_s=3.5))
        assert (seen["config"].limit_concurrency, seen["config"].timeout_keep_alive) == (21, 3.5)
