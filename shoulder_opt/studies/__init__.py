"""Design studies and Monte-Carlo campaigns (docs/studies.md): design metrics over the workspace,
a multi-objective geometry and cylinder search, and campaigns of seeded closed-loop runs streamed
to a Parquet dataset, all run serially, on a local Dask cluster or on a Dask scheduler. Needs the
``studies`` extra (dask distributed, pandas, pyarrow, pymoo, tqdm) for the parts that use it."""

from shoulder_opt.studies.campaign import (
    CampaignResult,
    TaskFailure,
    TaskStatus,
    read_results,
    run_campaign,
    run_task,
)
from shoulder_opt.studies.design import (
    DesignBounds,
    DesignResult,
    Verification,
    optimise_design,
    verify_design,
    write_design_outputs,
)
from shoulder_opt.studies.errors import CampaignError, SpecError, StudiesUnavailable, StudyError
from shoulder_opt.studies.execution import TaskRunner
from shoulder_opt.studies.metrics import DesignMetrics, MetricSettings, PoseMetrics, design_metrics, pose_metrics
from shoulder_opt.studies.report import campaign_report
from shoulder_opt.studies.spec import CampaignSpec, load_spec, parse_spec

__all__ = [
    "CampaignError",
    "CampaignResult",
    "CampaignSpec",
    "DesignBounds",
    "DesignMetrics",
    "DesignResult",
    "MetricSettings",
    "PoseMetrics",
    "SpecError",
    "StudiesUnavailable",
    "StudyError",
    "TaskFailure",
    "TaskRunner",
    "TaskStatus",
    "Verification",
    "campaign_report",
    "design_metrics",
    "load_spec",
    "optimise_design",
    "parse_spec",
    "pose_metrics",
    "read_results",
    "run_campaign",
    "run_task",
    "verify_design",
    "write_design_outputs",
]
