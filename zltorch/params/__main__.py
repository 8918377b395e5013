"""python -m zltorch.params: regenerate zltorch/kernels/zl_params.h from the parameter table."""

from pathlib import Path

from .table import kernel_header

if __name__ == "__main__":
    out = Path(__file__).resolve().parents[1] / "kernels" / "zl_params.h"
    out.write_text(kernel_header())
    print(f"wrote {out}")
