# Source this file (`. scripts/env.sh`) before running cargo by hand: it points tch's
# build at the PyTorch in the project's virtualenv (./.venv, or $SHAPESERVO_VENV). Binaries carry an rpath to its libraries, so running
# them needs nothing from here.
_shapeservo_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
export VIRTUAL_ENV="${SHAPESERVO_VENV:-$_shapeservo_root/.venv}"
case ":$PATH:" in
  *":$VIRTUAL_ENV/bin:"*) ;;
  *) export PATH="$VIRTUAL_ENV/bin:$PATH" ;;
esac
export LIBTORCH_USE_PYTORCH=1
unset _shapeservo_root
