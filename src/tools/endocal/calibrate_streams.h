/*
 * calibrate_streams.h — `endocal calibrate --hand H.csv --eye E.csv`: the calibration
 * from two raw, unsynchronized pose streams, with the camera-to-tracker time offset
 * given (--offset-ms) or estimated with X (--estimate-offset; timeoffset.h).
 */
#ifndef ENDOCAL_CALIBRATE_STREAMS_H
#define ENDOCAL_CALIBRATE_STREAMS_H

#include <stdint.h>

#include "endocal/calib.h"
#include "endocal/json.h"
#include "endocal/session_io.h"
#include "endocal/timeoffset.h"

#define STREAMS_DEFAULT_MAX_GAP_MS 50.0

struct streams_opts {
	const char *hand, *eye;          /* paths */
	enum session_stream_format fmt;  /* both files */
	int eye_inverse;                 /* the eye file holds T_grid_from_camera */
	int estimate;                    /* --estimate-offset */
	double offset_ms;                /* --offset-ms (default 0) */
	double max_gap_ms;               /* largest tracker interval interpolated across */
};

struct streams_info {
	struct streams_opts so;
	uint32_t n_hand, n_eye;                 /* poses read */
	uint32_t hand_repeated, eye_repeated;   /* dropped: same stamp as the one before */
	uint32_t hand_repeated_line;            /* line of the first one dropped */
	struct timeoffset_calib tc;
	uint32_t paired;                        /* pairs calibrated */
	double ms;                              /* time of the estimate and the calibration */
};

/* Reads, checks, pairs and calibrates; on failure prints why on stderr (file, line,
 * field) and returns the exit status 1; 0 on success with *r and *info filled. */
int streams_calibrate(const struct streams_opts *so, const struct calib_options *o, struct calib_report *r,
		      struct streams_info *info);

/* The offset lines of the text report and the keys of the JSON object. */
void streams_print_text(const struct streams_info *info);
void streams_print_json(struct json_writer *w, const struct streams_info *info);

#endif
