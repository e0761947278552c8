// See decls.h: declarations only, for ProcessGroupGloo.hpp.
#pragma once
#include "decls.h"
