"""Per-user calibration and fine-tuning: profiles (`profile`), the calibration procedure (`calibrate`),
the user's frame around any env (`frame`), profile -> config (`ranges`) and the fine-tune workflow (`finetune`)."""
